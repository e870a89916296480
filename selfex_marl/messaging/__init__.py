"""What crosses between agents, and how: declared message types, the neighbour bus, socket frames
(``docs/decentralisation.md``)."""

from __future__ import annotations

from selfex_marl.messaging.bus import (
    BusClosed,
    ChainTopology,
    DeliveryTimeout,
    Inbox,
    InProcessTransport,
    Mailbox,
    MessageBus,
    TopologyError,
    Transport,
)
from selfex_marl.messaging.errors import MessageError
from selfex_marl.messaging.framing import FrameDecoder, FrameError, encode_payload
from selfex_marl.messaging.messages import (
    ROUNDS,
    SELFEX_MESSAGES,
    Message,
    Round,
    Stimulation,
    Suppression,
    message_from_bytes,
    message_from_dict,
)
from selfex_marl.messaging.schema import NO_MESSAGES, MessageSet, WireMessage, message_format

__all__ = [
    "NO_MESSAGES",
    "ROUNDS",
    "SELFEX_MESSAGES",
    "BusClosed",
    "ChainTopology",
    "DeliveryTimeout",
    "FrameDecoder",
    "FrameError",
    "InProcessTransport",
    "Inbox",
    "Mailbox",
    "Message",
    "MessageBus",
    "MessageError",
    "MessageSet",
    "Round",
    "Stimulation",
    "Suppression",
    "TopologyError",
    "Transport",
    "WireMessage",
    "encode_payload",
    "message_from_bytes",
    "message_format",
    "message_from_dict",
]
