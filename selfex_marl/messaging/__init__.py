"""What crosses between agents, and how: messages, the neighbour bus, socket frames (``docs/decentralisation.md``)."""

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
from selfex_marl.messaging.framing import FrameDecoder, FrameError, encode_payload
from selfex_marl.messaging.messages import (
    ROUNDS,
    Message,
    MessageError,
    Round,
    Stimulation,
    Suppression,
    message_from_bytes,
    message_from_dict,
)

__all__ = [
    "ROUNDS",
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
    "Round",
    "Stimulation",
    "Suppression",
    "TopologyError",
    "Transport",
    "encode_payload",
    "message_from_bytes",
    "message_from_dict",
]
