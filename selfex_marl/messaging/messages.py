"""The only two things that may cross between agents: stimulation and suppression.

Both are frozen dataclasses of ids and numbers. A message belongs to one of two rounds
of the external-network exchange at the end of an interval (SPEC §4):

* ``SIGNAL`` (Figure 4): the sender's selected antibody got positive (``Stimulation``)
  or negative (``Suppression``) feedback. Carries the selected antibody's id, ``δ``,
  how many antibodies the sender holds now, and whether it reset (β) since its last
  signal. ``amounts`` is empty.
* ``AMOUNTS``: for every antibody ``y`` of the receiver, ``Σ_x r[x→y] c_x`` over the
  sender's antibodies (``Stimulation``) or ``Σ_x r[y→x] c_x`` (``Suppression``).
  The signal fields are left at their defaults.

No condition, action, utility or single concentration is ever part of a message.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import ClassVar, Literal

Round = Literal["signal", "amounts"]
ROUNDS: tuple[Round, ...] = ("signal", "amounts")


class MessageError(ValueError):
    """A message that is malformed, of an unknown type, or breaks the protocol."""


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

    def __post_init__(self) -> None:
        if self.round not in ROUNDS:
            raise MessageError(f"{self.TYPE}.round must be one of {ROUNDS}, got {self.round!r}")
        object.__setattr__(self, "amounts", tuple(map(float, self.amounts)))
        if not (math.isfinite(self.delta) and all(map(math.isfinite, self.amounts))):
            raise MessageError(f"{self.TYPE} from {self.sender!r} carries a non-finite number")

    def to_dict(self) -> dict:
        """Returns the message as a JSON-ready dict with its ``type``."""
        return {
            "type": self.TYPE, "sender": self.sender, "receiver": self.receiver, "interval": self.interval,
            "round": self.round, "antibody": self.antibody, "delta": self.delta,
            "antibody_count": self.antibody_count, "reset": self.reset, "amounts": list(self.amounts),
        }

    def to_bytes(self) -> bytes:
        """Serialises the message (UTF-8 JSON; floats round-trip exactly)."""
        return json.dumps(self.to_dict(), separators=(",", ":"), allow_nan=False).encode()


@dataclass(frozen=True, slots=True)
class Stimulation(_Message):
    """Positive feedback (signal round) or stimulation sums (amounts round)."""

    TYPE: ClassVar[str] = "Stimulation"


@dataclass(frozen=True, slots=True)
class Suppression(_Message):
    """Negative feedback (signal round) or suppression sums (amounts round)."""

    TYPE: ClassVar[str] = "Suppression"


Message = Stimulation | Suppression
MESSAGE_TYPES: dict[str, type[Stimulation] | type[Suppression]] = {
    "Stimulation": Stimulation,
    "Suppression": Suppression,
}
_FIELDS = ("sender", "receiver", "interval", "round", "antibody", "delta", "antibody_count", "reset", "amounts")


def message_from_dict(obj: object) -> Message:
    """Builds a message from :meth:`_Message.to_dict` output.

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
    checks = {
        "sender": str, "receiver": str, "interval": int, "round": str,
        "antibody": int, "antibody_count": int, "reset": bool,
    }
    for name, typ in checks.items():
        value = fields[name]
        if not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
            raise MessageError(f"{kind}.{name} must be {typ.__name__}, got {value!r}")
    if not isinstance(fields["delta"], (int, float)) or isinstance(fields["delta"], bool):
        raise MessageError(f"{kind}.delta must be a number, got {fields['delta']!r}")
    amounts = fields["amounts"]
    if not isinstance(amounts, list) or not all(type(a) in (int, float) for a in amounts):
        raise MessageError(f"{kind}.amounts must be a list of numbers")
    fields["delta"] = float(fields["delta"])
    fields["amounts"] = tuple(map(float, amounts))
    if not (math.isfinite(fields["delta"]) and all(map(math.isfinite, fields["amounts"]))):
        raise MessageError(f"{kind} carries a non-finite number")
    return MESSAGE_TYPES[kind](**fields)


def message_from_bytes(payload: bytes) -> Message:
    """Parses :meth:`_Message.to_bytes` output.

    Raises:
        MessageError: the bytes are not a valid message.
    """
    try:
        obj = json.loads(payload.decode())
    except (ValueError, RecursionError) as exc:  # bad UTF-8 or JSON, huge ints, deep nesting
        raise MessageError(f"malformed message bytes: {exc}") from None
    return message_from_dict(obj)
