"""Message types a controller declares, and the binary format derived from each.

A message type is a frozen dataclass that subclasses :class:`WireMessage`, with a type
code and fields of a few kinds only::

    @dataclass(frozen=True, slots=True)
    class Phase(WireMessage):
        CODE: ClassVar[int] = 1
        sender: str
        receiver: str
        interval: int
        phase: float

Every type has ``sender`` and ``receiver`` (agent ids) and ``interval`` (an int); a
type may also have ``round``, a ``Literal`` of round names, when a controller exchanges
more than once per interval. The other fields are numbers, ids and float arrays:

==========================  =================================  ======================
annotation                  value                              on the wire
==========================  =================================  ======================
``str``                     an id, UTF-8                       u16 length, then bytes
``int``                     an int (not a bool)                i64
``float``                   a finite number (ints accepted)    f64
``bool``                    ``True`` / ``False``               u8 (0/1)
``Literal["a", "b"]``       one of the names                   u8 index
``tuple[float, float]``     a fixed number of finite floats    f64 each
``tuple[float, ...]``       any number of finite floats        u32 count, f64 each
==========================  =================================  ======================

A message is checked when built (:class:`~selfex_marl.messaging.messages.MessageError`
naming the field) and cannot be changed afterwards.

Binary format (little-endian, no padding), derived from the field declarations: a header
``magic "SX", version 1, type code (u8)``; then the fixed-size fields grouped by kind,
each group in declaration order: the u8 fields (``Literal``, ``bool``), the u16 lengths
of the ids, the i64 ints, the f64 floats and fixed arrays, the u32 counts of the
variable arrays; then the ids' bytes; then the variable arrays' floats. SelfEx's two
types (:mod:`selfex_marl.messaging.messages`) are declared this way, and this rule gives
exactly their format. Floats cross as their IEEE bytes, so every message round-trips
exactly.

A :class:`MessageSet` is the set of types a controller exchanges: the bus takes one and
refuses any other type, and it decodes bytes and log lines into its types only.
"""

from __future__ import annotations

import math
import numbers
import struct
import typing
from collections.abc import Iterable
from dataclasses import dataclass, fields, is_dataclass
from functools import cache
from typing import Any, ClassVar, Literal

from selfex_marl.messaging.errors import MessageError

MAGIC, VERSION = b"SX", 1
_PREFIX = "<2sBB"
_PREFIX_SIZE = struct.calcsize(_PREFIX)
ENVELOPE = ("sender", "receiver", "interval")
"""The fields every message type has: who sends, to whom, at the end of which interval."""


class WireMessage:
    """Base class of every message type (see the module docstring for the rules).

    Subclass it with ``@dataclass(frozen=True, slots=True)`` and set ``CODE`` (1-255,
    unique within the controller's :class:`MessageSet`). ``TYPE`` is the class name.
    """

    __slots__ = ()
    CODE: ClassVar[int] = 0
    """The type's code on the wire (1-255)."""
    TYPE: ClassVar[str] = ""
    """The type's name in logs: the class name."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.TYPE = cls.__name__

    def __post_init__(self) -> None:
        for name, value in message_format(type(self)).check(self):
            object.__setattr__(self, name, value)

    def to_bytes(self) -> bytes:
        """Serialises the message in its binary format (floats round-trip exactly).

        Raises:
            MessageError: a field does not fit the format (an int beyond 64 bits, an id
                longer than 65535 bytes).
        """
        return message_format(type(self)).encode(self)

    def to_dict(self) -> dict[str, Any]:
        """Returns the message as a JSON-ready dict: ``type``, then every field."""
        out: dict[str, Any] = {"type": self.TYPE}
        for name in message_format(type(self)).names:
            value = getattr(self, name)
            out[name] = list(value) if isinstance(value, tuple) else value
        return out


@dataclass(frozen=True)
class _Field:
    name: str
    kind: str  # "id", "int", "float", "bool", "choice", "fixed", "array"
    choices: tuple[str, ...] = ()
    length: int = 0


def _field_kind(owner: str, name: str, hint: Any) -> _Field:
    """Returns how field ``name`` (annotation ``hint``) of type ``owner`` crosses the wire."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is str:
        return _Field(name, "id")
    if hint is bool:
        return _Field(name, "bool")
    if hint is int:
        return _Field(name, "int")
    if hint is float:
        return _Field(name, "float")
    if origin is Literal and args and all(type(a) is str for a in args) and len(args) < 256:
        return _Field(name, "choice", choices=tuple(args))
    if origin is tuple and args == (float, Ellipsis):
        return _Field(name, "array")
    if origin is tuple and args and all(a is float for a in args):
        return _Field(name, "fixed", length=len(args))
    raise MessageError(
        f"{owner}.{name}: a message field must be str, int, float, bool, a Literal of names, "
        f"tuple[float, ...] or tuple[float, float, ...]; got {hint!r}"
    )


def _is_number(value: object) -> bool:
    kind = type(value)
    return kind is float or kind is int or (kind is not bool and isinstance(value, numbers.Real))


def _finite_floats(owner: str, name: str, value: object) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, dict)) or not isinstance(value, Iterable):
        raise MessageError(f"{owner}.{name} must be a sequence of numbers, got {value!r}")
    items = tuple(value)
    if not all(type(v) is float for v in items) and not all(map(_is_number, items)):  # not bool, not nested
        raise MessageError(f"{owner}.{name} must be a sequence of numbers, got {value!r}")
    return tuple(map(float, items))


class MessageFormat:
    """The checks and the binary codec derived from one message type's declaration.

    Built (and cached) by :func:`message_format`; not meant to be built by hand.
    """

    def __init__(self, cls: type[WireMessage]) -> None:
        owner = cls.__name__
        if not (isinstance(cls, type) and issubclass(cls, WireMessage) and is_dataclass(cls)):
            raise MessageError(f"{owner} is not a dataclass subclassing WireMessage")
        if not cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
            raise MessageError(f"{owner} must be a frozen dataclass (@dataclass(frozen=True, slots=True))")
        if not (type(cls.CODE) is int and 1 <= cls.CODE <= 255):
            raise MessageError(f"{owner}.CODE must be an int in 1..255, got {cls.CODE!r}")
        hints = typing.get_type_hints(cls)
        self.cls, self.type_name, self.code = cls, owner, cls.CODE
        self.fields = tuple(_field_kind(owner, f.name, hints[f.name]) for f in fields(cls))
        self.names = tuple(f.name for f in self.fields)
        kinds = {f.name: f.kind for f in self.fields}
        for name, kind in zip(ENVELOPE, ("id", "id", "int")):
            if kinds.get(name) != kind:
                raise MessageError(f"{owner} needs the field {name}: {'str' if kind == 'id' else 'int'}")
        if "round" in kinds and kinds["round"] != "choice":
            raise MessageError(f"{owner}.round must be a Literal of round names")
        self.rounds: tuple[str, ...] = next((f.choices for f in self.fields if f.name == "round"), ())
        """The round names of the ``round`` field, or ``()`` for a type without one."""
        kinds_by_group = ("choice bool", "id", "int", "float fixed", "array")
        group = {kinds: [f for f in self.fields if f.kind in kinds.split()] for kinds in kinds_by_group}
        self._small, self._ids, self._ints = group["choice bool"], group["id"], group["int"]
        self._floats, self._arrays = group["float fixed"], group["array"]
        self._id_names = tuple(f.name for f in self._ids)
        self._int_names = tuple(f.name for f in self._ints)
        self._array_names = tuple(f.name for f in self._arrays)
        layout = (
            "B" * len(self._small) + "H" * len(self._ids) + "q" * len(self._ints)
            + "".join("d" * (f.length or 1) for f in self._floats) + "I" * len(self._arrays)
        )
        self._header = struct.Struct(_PREFIX + layout)

    # -- building -----------------------------------------------------------------------

    def check(self, message: WireMessage) -> list[tuple[str, Any]]:
        """Checks every field of a new message; returns the normalised values to store.

        Raises:
            MessageError: a field of the wrong type, an unknown round name, a non-finite number.
        """
        owner, normalised, finite = self.type_name, [], True
        for f in self.fields:
            value = getattr(message, f.name)
            kind = f.kind
            if kind == "id":
                if type(value) is not str:
                    raise MessageError(f"{owner}.{f.name} must be str, got {value!r}")
            elif kind == "int":
                if not isinstance(value, int) or isinstance(value, bool):
                    raise MessageError(f"{owner}.{f.name} must be an int, got {value!r}")
            elif kind == "bool":
                if type(value) is not bool:
                    raise MessageError(f"{owner}.{f.name} must be a bool, got {value!r}")
            elif kind == "choice":
                if type(value) is not str or value not in f.choices:
                    raise MessageError(f"{owner}.{f.name} must be one of {f.choices}, got {value!r}")
            elif kind == "float":
                if not _is_number(value):
                    raise MessageError(f"{owner}.{f.name} must be a number, got {value!r}")
                value = float(value)
                finite = finite and math.isfinite(value)
                normalised.append((f.name, value))
            else:
                floats = _finite_floats(owner, f.name, value)
                if kind == "fixed" and len(floats) != f.length:
                    raise MessageError(f"{owner}.{f.name} must hold {f.length} floats, got {len(floats)}")
                finite = finite and all(map(math.isfinite, floats))
                normalised.append((f.name, floats))
        if not finite:
            sender = getattr(message, "sender", None)
            raise MessageError(f"{owner} from {sender!r} carries a non-finite number")
        return normalised

    # -- bytes ----------------------------------------------------------------------------

    def encode(self, message: WireMessage) -> bytes:
        """Returns the message's bytes (see the module docstring for the layout).

        Raises:
            MessageError: a field does not fit the format.
        """
        get = message.__getattribute__
        ids = [get(name).encode() for name in self._id_names]
        values: list[Any] = [MAGIC, VERSION, self.code]
        for f in self._small:
            values.append(f.choices.index(get(f.name)) if f.kind == "choice" else get(f.name))
        values.extend(map(len, ids))
        values.extend(get(name) for name in self._int_names)
        for f in self._floats:
            value = get(f.name)
            values.extend(value) if f.kind == "fixed" else values.append(value)
        arrays = [get(name) for name in self._array_names]
        values.extend(map(len, arrays))
        try:
            header = self._header.pack(*values)
        except struct.error as exc:
            raise MessageError(f"{self.type_name} from {get('sender')!r} does not fit the wire format: {exc}") from None
        return b"".join((header, *ids, *(struct.pack(f"<{len(a)}d", *a) for a in arrays)))

    def decode(self, payload: bytes | bytearray | memoryview) -> WireMessage:
        """Reads a message of this type from its bytes (the type code was read already).

        Raises:
            MessageError: the bytes are not a valid message of this type (each reason named).
        """
        size = self._header.size
        if len(payload) < size:
            raise MessageError(f"malformed {self.type_name}: {len(payload)} bytes, shorter than the {size}-byte header")
        values = self._header.unpack_from(payload)
        out: dict[str, Any] = {}
        i = 3
        for f in self._small:
            raw = values[i]
            i += 1
            if f.kind == "bool":
                if raw > 1:
                    raise MessageError(f"malformed {self.type_name}: {f.name} flag {raw}")
                out[f.name] = raw == 1
            elif raw >= len(f.choices):
                raise MessageError(f"malformed {self.type_name}: {f.name} code {raw}")
            else:
                out[f.name] = f.choices[raw]
        id_lengths = values[i:i + len(self._ids)]
        i += len(self._ids)
        for name in self._int_names:
            out[name] = values[i]
            i += 1
        floats_start = i
        for f in self._floats:
            if f.kind == "fixed":
                out[f.name] = values[i:i + f.length]
                i += f.length
            else:
                out[f.name] = values[i]
                i += 1
        floats = values[floats_start:i]
        counts = values[i:]
        expected = size + sum(id_lengths) + 8 * sum(counts)
        if len(payload) != expected:
            raise MessageError(f"malformed {self.type_name}: {len(payload)} bytes, the header announces {expected}")
        offset = size
        try:
            for name, length in zip(self._id_names, id_lengths):
                out[name] = bytes(payload[offset:offset + length]).decode()
                offset += length
        except UnicodeDecodeError:
            raise MessageError(f"malformed {self.type_name}: an agent id is not UTF-8") from None
        finite = all(map(math.isfinite, floats))
        for name, count in zip(self._array_names, counts):
            array = struct.unpack_from(f"<{count}d", payload, offset)
            offset += 8 * count
            finite = finite and all(map(math.isfinite, array))
            out[name] = array
        if not finite:
            raise MessageError(f"{self.type_name} from {out.get('sender')!r} carries a non-finite number")
        # every field has its type by construction of the format: skip __post_init__'s checks
        message = object.__new__(self.cls)
        for name in self.names:
            object.__setattr__(message, name, out[name])
        return message

    # -- log lines ------------------------------------------------------------------------

    def from_fields(self, values: dict[str, Any]) -> WireMessage:
        """Builds a message from the fields of a :meth:`WireMessage.to_dict` (without ``type``).

        Raises:
            MessageError: a missing or extra field, or a field of the wrong type.
        """
        missing, extra = set(self.names) - set(values), set(values) - set(self.names)
        if missing or extra:
            raise MessageError(f"{self.type_name} fields wrong: missing {sorted(missing)}, unexpected {sorted(extra)}")
        for f in self.fields:
            if f.kind in ("fixed", "array") and not isinstance(values[f.name], list):
                raise MessageError(f"{self.type_name}.{f.name} must be a list of numbers")
        return self.cls(**values)


@cache
def message_format(cls: type[WireMessage]) -> MessageFormat:
    """Returns the (cached) format of message type ``cls``.

    Raises:
        MessageError: ``cls`` breaks a rule of the module docstring (the reason named).
    """
    return MessageFormat(cls)


class MessageSet:
    """The message types one controller exchanges: nothing else crosses its bus.

    Args:
        types: the message types (each a :class:`WireMessage` dataclass), with distinct
            codes; either every type has a ``round`` field or none has.

    Raises:
        MessageError: a type breaks a rule, two types share a code or a name, or only
            some types have a ``round``.
    """

    def __init__(self, types: Iterable[type[WireMessage]]) -> None:
        self.types: tuple[type[WireMessage], ...] = tuple(types)
        formats = [message_format(t) for t in self.types]
        self._by_code = {f.code: f for f in formats}
        self._by_name = {f.type_name: f for f in formats}
        if len(self._by_code) != len(formats) or len(self._by_name) != len(formats):
            raise MessageError(f"message types need distinct codes and names: {self.describe()}")
        with_round = {bool(f.rounds) for f in formats}
        if len(with_round) > 1:
            raise MessageError(f"either every message type has a round field or none has: {self.describe()}")
        rounds: list[str] = []
        for f in formats:
            rounds.extend(r for r in f.rounds if r not in rounds)
        self.rounds: tuple[str, ...] = tuple(rounds)
        """Round names in exchange order (first appearance over the types); ``()`` without rounds."""

    def describe(self) -> str:
        """The types as ``Name (code)``, for error messages."""
        return ", ".join(f"{t.__name__} ({getattr(t, 'CODE', '?')})" for t in self.types) or "none"

    def __contains__(self, cls: object) -> bool:
        return cls in self.types

    def __eq__(self, other: object) -> bool:
        return isinstance(other, MessageSet) and other.types == self.types

    def __hash__(self) -> int:
        return hash(self.types)

    def __repr__(self) -> str:
        return f"MessageSet({self.describe()})"

    def round_index(self, round: str | None) -> int:
        """Returns the position of ``round`` in the exchange (``None`` for a set without rounds).

        Raises:
            MessageError: ``round`` is not a round of this set.
        """
        if not self.rounds and round is None:
            return 0
        try:
            return self.rounds.index(round)  # type: ignore[arg-type]
        except ValueError:
            allowed = self.rounds or (None,)
            raise MessageError(f"round must be one of {allowed}, got {round!r}") from None

    def round_name(self, index: int) -> str | None:
        """The round at ``index`` (``None`` for a set without rounds)."""
        return self.rounds[index] if self.rounds else None

    def round_of(self, message: WireMessage) -> int:
        """The position of ``message``'s round in the exchange (0 for a set without rounds)."""
        return self.rounds.index(message.round) if self.rounds else 0  # type: ignore[attr-defined]

    def from_bytes(self, payload: bytes | bytearray | memoryview) -> WireMessage:
        """Parses :meth:`WireMessage.to_bytes` output into one of this set's types.

        Raises:
            MessageError: not bytes, not a message, a type code outside the set, or bytes
                that are not a valid message of that type (each reason named).
        """
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise MessageError(f"a message must be bytes, got {type(payload).__name__}")
        if len(payload) < _PREFIX_SIZE:
            raise MessageError(f"malformed message: {len(payload)} bytes, shorter than the {_PREFIX_SIZE}-byte header")
        magic, version, code = struct.unpack_from(_PREFIX, payload)
        if magic != MAGIC or version != VERSION:
            raise MessageError(f"malformed message: bad magic/version {magic!r}/{version}")
        if code not in self._by_code:
            raise MessageError(
                f"unknown message type code {code}; allowed: {sorted(self._by_code)} ({self.describe()})")
        return self._by_code[code].decode(payload)

    def from_dict(self, obj: object) -> WireMessage:
        """Builds a message from :meth:`WireMessage.to_dict` output (e.g. a line of a messages log).

        Raises:
            MessageError: not a dict, a type outside the set, a missing or extra field, or a
                field of the wrong type.
        """
        if not isinstance(obj, dict):
            raise MessageError(f"a message must be a JSON object, got {type(obj).__name__}")
        kind = obj.get("type")
        if kind not in self._by_name:
            raise MessageError(f"unknown message type {kind!r}; allowed: {sorted(self._by_name)}")
        return self._by_name[kind].from_fields({k: v for k, v in obj.items() if k != "type"})


NO_MESSAGES = MessageSet(())
"""The set of a controller whose units exchange nothing (the patterns)."""
