"""The only two things that may cross between agents: stimulation and suppression.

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

Wire format (little-endian): a fixed header ``magic "SX", version 1, type (1 =
Stimulation, 2 = Suppression), round (0 = signal, 1 = amounts), reset (0/1), sender
length (u16), receiver length (u16), interval, antibody, antibody_count (i64 each),
delta (f64), amount count (u32)``, then the UTF-8 sender and receiver ids, then the
amounts as f64.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import ClassVar, Literal

Round = Literal["signal", "amounts"]
ROUNDS: tuple[Round, ...] = ("signal", "amounts")

_HEADER = struct.Struct("<2sBBBBHHqqqdI")
_MAGIC, _VERSION = b"SX", 1


class MessageError(ValueError):
    """A message that is malformed, of an unknown type, or breaks the protocol."""


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True, slots=True)
class _Message:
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

    TYPE: ClassVar[str] = ""
    CODE: ClassVar[int] = 0

    def __post_init__(self) -> None:
        name = self.TYPE
        if type(self.sender) is not str or type(self.receiver) is not str:
            raise MessageError(f"{name}.sender and .receiver must be str, got {self.sender!r}, {self.receiver!r}")
        if self.round not in ROUNDS:
            raise MessageError(f"{name}.round must be one of {ROUNDS}, got {self.round!r}")
        for key in ("interval", "antibody", "antibody_count"):
            if not _is_int(getattr(self, key)):
                raise MessageError(f"{name}.{key} must be an int, got {getattr(self, key)!r}")
        if type(self.reset) is not bool:
            raise MessageError(f"{name}.reset must be a bool, got {self.reset!r}")
        if not isinstance(self.delta, (int, float)) or isinstance(self.delta, bool):
            raise MessageError(f"{name}.delta must be a number, got {self.delta!r}")
        try:
            amounts = tuple(map(float, self.amounts))
        except (TypeError, ValueError):
            raise MessageError(f"{name}.amounts must be numbers, got {self.amounts!r}") from None
        object.__setattr__(self, "delta", float(self.delta))
        object.__setattr__(self, "amounts", amounts)
        if not (math.isfinite(self.delta) and all(map(math.isfinite, amounts))):
            raise MessageError(f"{name} from {self.sender!r} carries a non-finite number")

    def to_dict(self) -> dict:
        """Returns the message as a JSON-ready dict with its ``type``."""
        return {
            "type": self.TYPE, "sender": self.sender, "receiver": self.receiver, "interval": self.interval,
            "round": self.round, "antibody": self.antibody, "delta": self.delta,
            "antibody_count": self.antibody_count, "reset": self.reset, "amounts": list(self.amounts),
        }

    def to_bytes(self) -> bytes:
        """Serialises the message in the binary wire format (floats round-trip exactly).

        Raises:
            MessageError: a field does not fit the format (an int beyond 64 bits, an id
                longer than 65535 bytes).
        """
        sender, receiver = self.sender.encode(), self.receiver.encode()
        try:
            header = _HEADER.pack(
                _MAGIC, _VERSION, self.CODE, ROUNDS.index(self.round), self.reset, len(sender), len(receiver),
                self.interval, self.antibody, self.antibody_count, self.delta, len(self.amounts),
            )
        except struct.error as exc:
            raise MessageError(f"{self.TYPE} from {self.sender!r} does not fit the wire format: {exc}") from None
        return b"".join((header, sender, receiver, struct.pack(f"<{len(self.amounts)}d", *self.amounts)))


@dataclass(frozen=True, slots=True)
class Stimulation(_Message):
    """Positive feedback (signal round) or stimulation sums (amounts round)."""

    TYPE: ClassVar[str] = "Stimulation"
    CODE: ClassVar[int] = 1


@dataclass(frozen=True, slots=True)
class Suppression(_Message):
    """Negative feedback (signal round) or suppression sums (amounts round)."""

    TYPE: ClassVar[str] = "Suppression"
    CODE: ClassVar[int] = 2


Message = Stimulation | Suppression
MESSAGE_TYPES: dict[str, type[Stimulation] | type[Suppression]] = {
    "Stimulation": Stimulation,
    "Suppression": Suppression,
}
_BY_CODE = {cls.CODE: cls for cls in MESSAGE_TYPES.values()}
_FIELDS = ("sender", "receiver", "interval", "round", "antibody", "delta", "antibody_count", "reset", "amounts")


def message_from_dict(obj: object) -> Message:
    """Builds a message from :meth:`_Message.to_dict` output (e.g. a line of a messages log).

    Raises:
        MessageError: unknown type, missing or extra field, or a field of the wrong type.
    """
    if not isinstance(obj, dict):
        raise MessageError(f"a message must be a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind not in MESSAGE_TYPES:
        raise MessageError(f"unknown message type {kind!r}; allowed: {sorted(MESSAGE_TYPES)}")
    fields = {k: v for k, v in obj.items() if k != "type"}
    if set(fields) != set(_FIELDS):
        missing, extra = set(_FIELDS) - set(fields), set(fields) - set(_FIELDS)
        raise MessageError(f"{kind} fields wrong: missing {sorted(missing)}, unexpected {sorted(extra)}")
    amounts = fields["amounts"]
    if not isinstance(amounts, list) or not all(type(a) in (int, float) for a in amounts):
        raise MessageError(f"{kind}.amounts must be a list of numbers")
    return MESSAGE_TYPES[kind](**fields)


def message_from_bytes(payload: bytes) -> Message:
    """Parses :meth:`_Message.to_bytes` output.

    Raises:
        MessageError: the bytes are not a valid message (each reason named).
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MessageError(f"a message must be bytes, got {type(payload).__name__}")
    if len(payload) < _HEADER.size:
        raise MessageError(f"malformed message: {len(payload)} bytes, shorter than the {_HEADER.size}-byte header")
    (magic, version, code, round_code, reset, sender_len, receiver_len,
     interval, antibody, antibody_count, delta, count) = _HEADER.unpack_from(payload)
    if magic != _MAGIC or version != _VERSION:
        raise MessageError(f"malformed message: bad magic/version {magic!r}/{version}")
    if code not in _BY_CODE:
        raise MessageError(f"unknown message type code {code}; allowed: {sorted(_BY_CODE)}")
    if round_code >= len(ROUNDS) or reset > 1:
        raise MessageError(f"malformed message: round code {round_code}, reset flag {reset}")
    expected = _HEADER.size + sender_len + receiver_len + 8 * count
    if len(payload) != expected:
        raise MessageError(f"malformed message: {len(payload)} bytes, the header announces {expected}")
    start = _HEADER.size
    try:
        sender = bytes(payload[start:start + sender_len]).decode()
        receiver = bytes(payload[start + sender_len:start + sender_len + receiver_len]).decode()
    except UnicodeDecodeError:
        raise MessageError("malformed message: an agent id is not UTF-8") from None
    amounts = struct.unpack_from(f"<{count}d", payload, start + sender_len + receiver_len)
    if not (math.isfinite(delta) and all(map(math.isfinite, amounts))):
        raise MessageError(f"{_BY_CODE[code].TYPE} from {sender!r} carries a non-finite number")
    # every field has its type by construction of the format: skip __post_init__'s checks
    message = object.__new__(_BY_CODE[code])
    values = (sender, receiver, interval, ROUNDS[round_code], antibody, delta, antibody_count, bool(reset), amounts)
    for name, value in zip(_FIELDS, values):
        object.__setattr__(message, name, value)
    return message
