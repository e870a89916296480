"""SelfEx's two message types, the only things that cross between its agents: stimulation and suppression.

Both are frozen dataclasses of ids and numbers, checked when built. A message belongs
to one of two rounds of the external-network exchange at the end of an interval
(``docs/decentralisation.md``):

* ``"signal"`` (Figure 4): the sender's selected antibody got positive (``Stimulation``)
  or negative (``Suppression``) feedback. Carries the selected antibody's id, ``δ``,
  how many antibodies the sender holds now, and whether it reset (β) since its last
  signal. ``amounts`` is empty.
* ``"amounts"``: for every antibody ``y`` of the receiver, ``Σ_x r[x→y] c_x`` over the
  sender's antibodies (``Stimulation``) or ``Σ_x r[y→x] c_x`` (``Suppression``).
  The signal fields are left at their defaults.

No condition, action, utility or single concentration is ever part of a message.

Two encodings: :meth:`~_Message.to_bytes` is the compact binary wire format (below),
exact for every float; :meth:`~_Message.to_dict` is the JSON-ready form of the logs
(``selfex run --messages``), read back by :func:`message_from_dict`.

Both are declared with :mod:`selfex_marl.messaging.schema`, which derives their wire
format (little-endian): a fixed header ``magic "SX", version 1, type (1 = Stimulation,
2 = Suppression), round (0 = signal, 1 = amounts), reset (0/1), sender length (u16),
receiver length (u16), interval, antibody, antibody_count (i64 each), delta (f64),
amount count (u32)``, then the UTF-8 sender and receiver ids, then the amounts as f64.
Each is at most 64 KiB on the wire (``MAX_BYTES``), which the bus enforces.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

from selfex_marl.messaging.errors import MessageError
from selfex_marl.messaging.schema import MessageSet, WireMessage

Round = Literal["signal", "amounts"]
ROUNDS: tuple[Round, ...] = ("signal", "amounts")

__all__ = [
    "MESSAGE_TYPES", "ROUNDS", "SELFEX_MESSAGES", "Message", "MessageError", "Round", "Stimulation",
    "Suppression", "message_from_bytes", "message_from_dict",
]


@dataclass(frozen=True, slots=True)
class _Message(WireMessage):
    MAX_BYTES: ClassVar[int] = 1 << 16
    """64 KiB: the amounts of about 8,000 receiver antibodies (``n_antibodies`` is 50 by default)."""

    sender: str
    """Agent id of the sender, e.g. ``"unit_3"``."""
    receiver: str
    """Agent id of the receiver; must be a chain neighbour of the sender."""
    interval: int
    """Index of the time interval whose end this message belongs to."""
    round: Round
    """``"signal"`` or ``"amounts"`` (see the module docstring)."""
    antibody: int = -1
    """Signal round: id of the sender's selected antibody."""
    delta: float = 0.0
    """Signal round: δ = |ΔS_o − ΔS_exp| of the sender's selected antibody."""
    antibody_count: int = 0
    """Signal round: how many antibodies the sender holds."""
    reset: bool = False
    """Signal round: the sender reset its network (β mutation) since its last signal."""
    amounts: tuple[float, ...] = field(default=())
    """Amounts round: one aggregated affinity-weighted concentration per receiver antibody."""


@dataclass(frozen=True, slots=True)
class Stimulation(_Message):
    """Positive feedback (signal round) or stimulation sums (amounts round)."""

    CODE: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class Suppression(_Message):
    """Negative feedback (signal round) or suppression sums (amounts round)."""

    CODE: ClassVar[int] = 2


Message = Stimulation | Suppression
SELFEX_MESSAGES = MessageSet((Stimulation, Suppression))
"""The message types SelfEx declares."""
MESSAGE_TYPES: dict[str, type[Stimulation] | type[Suppression]] = {
    "Stimulation": Stimulation,
    "Suppression": Suppression,
}


def message_from_dict(obj: object) -> Message:
    """Builds a SelfEx message from :meth:`~WireMessage.to_dict` output (e.g. a line of a messages log).

    Raises:
        MessageError: unknown type, missing or extra field, or a field of the wrong type.
    """
    return SELFEX_MESSAGES.from_dict(obj)  # type: ignore[return-value]


def message_from_bytes(payload: bytes) -> Message:
    """Parses :meth:`~WireMessage.to_bytes` output of a SelfEx message.

    Raises:
        MessageError: the bytes are not a valid message (each reason named).
    """
    return SELFEX_MESSAGES.from_bytes(payload)  # type: ignore[return-value]
