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
naming the field) and cannot be changed afterwards. A type bounds the size of its
messages on the wire with ``MAX_BYTES`` (:data:`DEFAULT_MAX_BYTES` unless declared); the
bus refuses a larger message.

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
from functools import cache, lru_cache
from typing import Any, ClassVar, Literal

from selfex_marl.messaging.errors import MessageError

MAGIC, VERSION = b"SX", 1
_PREFIX = "<2sBB"
_PREFIX_SIZE = struct.calcsize(_PREFIX)
_PLAIN_NUMBERS = frozenset((float, int))
_FLOAT = frozenset((float,))
DEFAULT_MAX_BYTES = 1024
"""A message type's size bound (``MAX_BYTES``) unless it declares its own."""
ENVELOPE = ("sender", "receiver", "interval")
"""The fields every message type has: who sends, to whom, at the end of which interval."""


class WireMessage:
    """Base class of every message type (see the module docstring for the rules).

    Subclass it with ``@dataclass(frozen=True, slots=True)`` and set ``CODE`` (1-255,
    unique within the controller's :class:`MessageSet`), and ``MAX_BYTES`` when a message
    may be longer than :data:`DEFAULT_MAX_BYTES`. ``TYPE`` is the class name.
    """

    __slots__ = ()
    CODE: ClassVar[int] = 0
    """The type's code on the wire (1-255)."""
    TYPE: ClassVar[str] = ""
    """The type's name in logs: the class name."""
    MAX_BYTES: ClassVar[int] = DEFAULT_MAX_BYTES
    """The largest a message of this type may be on the wire, in bytes; the bus refuses a larger one."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.TYPE = cls.__name__

    def __post_init__(self) -> None:
        message_format(type(self)).check(self)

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
    """``value`` as a tuple of floats (finiteness is the caller's), or :class:`MessageError`."""
    if type(value) is tuple or type(value) is list:
        items = value
    elif isinstance(value, (str, bytes, dict)) or not isinstance(value, Iterable):
        raise MessageError(f"{owner}.{name} must be a sequence of numbers, got {value!r}")
    else:
        items = tuple(value)
    kinds = set(map(type, items))
    if kinds <= _FLOAT and type(items) is tuple:  # e.g. from ndarray.tolist(): already what is kept
        return items
    if not kinds <= _PLAIN_NUMBERS and not all(map(_is_number, items)):  # not bool, not nested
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
        if not (type(cls.MAX_BYTES) is int and cls.MAX_BYTES >= self._header.size):
            raise MessageError(f"{owner}.MAX_BYTES must be an int of at least its {self._header.size}-byte header, "
                               f"got {cls.MAX_BYTES!r}")
        self.max_bytes: int = cls.MAX_BYTES
        """The largest a message of this type may be on the wire, in bytes (``MAX_BYTES``)."""
        self.check, self.encode, self.decode = _compile(self)
        """``check(message)`` validates and normalises a new message in place (raising
        :class:`MessageError` naming the field); ``encode(message)`` returns its bytes
        (raising when a field does not fit the format); ``decode(payload)`` reads a message
        of this type (the type code was read already), each malformation named."""

    # check(message), encode(message) -> bytes, decode(payload) -> message: compiled in
    # __init__ by _compile (as dataclasses compiles __init__), one straight-line function
    # per type, for speed: a message is built, encoded and decoded once per hop.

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


def _all_finite(values: tuple[float, ...]) -> bool:
    """Whether every float is finite: their sum is finite only then (the exact check where it overflows)."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


@lru_cache(maxsize=256)
def _floats(count: int) -> struct.Struct:
    """The little-endian struct of ``count`` f64 (the cache keeps the format from being parsed per message)."""
    return struct.Struct(f"<{count}d")


def _compile(fmt: MessageFormat) -> tuple[Any, Any, Any]:
    """Returns the check, encode and decode functions of ``fmt``, compiled from generated source."""
    owner = fmt.type_name
    env: dict[str, Any] = {
        "MessageError": MessageError, "isfinite": math.isfinite, "is_number": _is_number,
        "finite_floats": _finite_floats, "setattr": object.__setattr__, "new": object.__new__, "cls": fmt.cls,
        "struct_error": struct.error, "pack": fmt._header.pack, "unpack_from": fmt._header.unpack_from,
        "all_finite": _all_finite,
        "pack_floats": lambda values: _floats(len(values)).pack(*values),
        "unpack_floats": lambda count, payload, offset: _floats(count).unpack_from(payload, offset),
        "MAGIC": MAGIC, "VERSION": VERSION, "CODE": fmt.code, "SIZE": fmt._header.size,
    }
    for f in fmt.fields:
        if f.kind == "choice":
            env[f"choices_{f.name}"], env[f"index_{f.name}"] = f.choices, {c: i for i, c in enumerate(f.choices)}
    check = ["def check(m):", "    finite = True"]
    for f in fmt.fields:
        n, get = f.name, f"m.{f.name}"
        fail = f'raise MessageError(f"{owner}.{n} must be '
        if f.kind == "id":
            check.append(f'    if type({get}) is not str: {fail}str, got {{{get}!r}}")')
        elif f.kind == "int":
            check.append(f'    if not isinstance({get}, int) or isinstance({get}, bool): {fail}an int, got {{{get}!r}}")')
        elif f.kind == "bool":
            check.append(f'    if type({get}) is not bool: {fail}a bool, got {{{get}!r}}")')
        elif f.kind == "choice":
            check.append(f'    if type({get}) is not str or {get} not in choices_{n}: '
                         f'{fail}one of {{choices_{n}}}, got {{{get}!r}}")')
        elif f.kind == "float":
            check += [f"    v = {get}", f'    if not is_number(v): {fail}a number, got {{v!r}}")',
                      "    v = float(v)", "    finite = finite and isfinite(v)", f'    setattr(m, "{n}", v)']
        else:
            check.append(f'    v = finite_floats("{owner}", "{n}", {get})')
            if f.kind == "fixed":
                check.append(f'    if len(v) != {f.length}: '
                             f'raise MessageError(f"{owner}.{n} must hold {f.length} floats, got {{len(v)}}")')
            check += ["    finite = finite and all_finite(v)", f'    setattr(m, "{n}", v)']
    check.append(f'    if not finite: raise MessageError(f"{owner} from {{m.sender!r}} carries a non-finite number")')

    small = [f"index_{f.name}[m.{f.name}]" if f.kind == "choice" else f"m.{f.name}" for f in fmt._small]
    floats = [f"*m.{f.name}" if f.kind == "fixed" else f"m.{f.name}" for f in fmt._floats]
    encode = ["def encode(m):"]
    encode += [f"    id{i} = m.{n}.encode()" for i, n in enumerate(fmt._id_names)]
    encode += [f"    a{i} = m.{n}" for i, n in enumerate(fmt._array_names)]
    values = ["MAGIC", "VERSION", "CODE", *small, *(f"len(id{i})" for i in range(len(fmt._ids))),
              *(f"m.{n}" for n in fmt._int_names), *floats, *(f"len(a{i})" for i in range(len(fmt._arrays)))]
    encode += ["    try:", f"        header = pack({', '.join(values)})", "    except struct_error as exc:",
               f'        raise MessageError(f"{owner} from {{m.sender!r}} does not fit the wire format: {{exc}}") '
               "from None"]
    parts = ["header", *(f"id{i}" for i in range(len(fmt._ids))),
             *(f"pack_floats(a{i})" for i in range(len(fmt._arrays)))]
    encode.append(f"    return b''.join(({', '.join(parts)},))")

    names: dict[str, str] = {}
    header_vars = ["_", "_", "_"]
    for i, f in enumerate(fmt._small):
        header_vars.append(f"s{i}")
    header_vars += [f"l{i}" for i in range(len(fmt._ids))]
    for i, n in enumerate(fmt._int_names):
        header_vars.append(f"i{i}")
        names[n] = f"i{i}"
    for i, f in enumerate(fmt._floats):
        if f.kind == "fixed":
            header_vars += [f"f{i}_{k}" for k in range(f.length)]
            names[f.name] = "(" + "".join(f"f{i}_{k}, " for k in range(f.length)) + ")"
        else:
            header_vars.append(f"f{i}")
            names[f.name] = f"f{i}"
    header_vars += [f"c{i}" for i in range(len(fmt._arrays))]
    decode = ["def decode(payload):", "    if len(payload) < SIZE:",
              f'        raise MessageError(f"malformed {owner}: {{len(payload)}} bytes, shorter than the '
              f'{{SIZE}}-byte header")', f"    ({', '.join(header_vars)},) = unpack_from(payload)"]
    for i, f in enumerate(fmt._small):
        if f.kind == "bool":
            decode += [f'    if s{i} > 1: raise MessageError(f"malformed {owner}: {f.name} flag {{s{i}}}")']
            names[f.name] = f"s{i} == 1"
        else:
            decode += [f"    if s{i} >= {len(f.choices)}: "
                       f'raise MessageError(f"malformed {owner}: {f.name} code {{s{i}}}")']
            names[f.name] = f"choices_{f.name}[s{i}]"
    sizes = ["SIZE", *(f"l{i}" for i in range(len(fmt._ids))), *(f"8 * c{i}" for i in range(len(fmt._arrays)))]
    decode += [f"    expected = {' + '.join(sizes)}", "    if len(payload) != expected:",
               f'        raise MessageError(f"malformed {owner}: {{len(payload)}} bytes, the header announces '
               f'{{expected}}")', "    o = SIZE", "    try:"]
    for i, n in enumerate(fmt._id_names):
        decode += [f"        d{i} = bytes(payload[o:o + l{i}]).decode()", f"        o += l{i}"]
        names[n] = f"d{i}"
    decode += ["    except UnicodeDecodeError:",
               f'        raise MessageError("malformed {owner}: an agent id is not UTF-8") from None']
    for i, n in enumerate(fmt._array_names):
        decode += [f"    a{i} = unpack_floats(c{i}, payload, o)", f"    o += 8 * c{i}"]
        names[n] = f"a{i}"
    finite = [f"isfinite(f{i})" if f.kind == "float" else f"all_finite({names[f.name]})"
              for i, f in enumerate(fmt._floats)] + [f"all_finite(a{i})" for i in range(len(fmt._arrays))]
    if finite:
        decode += [f"    if not ({' and '.join(finite)}):",
                   f'        raise MessageError(f"{owner} from {{{names["sender"]}!r}} carries a non-finite number")']
    # every field has its type by construction of the format: skip __post_init__'s checks
    decode += ["    m = new(cls)", *(f'    setattr(m, "{n}", {names[n]})' for n in fmt.names), "    return m"]
    exec(compile("\n".join(check + encode + decode) + "\n", f"<message format {owner}>", "exec"), env)  # noqa: S102
    return env["check"], env["encode"], env["decode"]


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
