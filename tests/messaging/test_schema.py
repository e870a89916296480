"""Declared message types: the derived binary format, its checks, and the bus enforcing a set."""

from __future__ import annotations

import asyncio
import struct
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
import pytest

from selfex_marl.messaging import MessageBus, MessageError, MessageSet, TopologyError, WireMessage
from selfex_marl.messaging.messages import SELFEX_MESSAGES, Stimulation


@dataclass(frozen=True, slots=True)
class Probe(WireMessage):
    CODE: ClassVar[int] = 7
    sender: str
    receiver: str
    interval: int
    phase: float
    count: int
    flag: bool
    mode: Literal["a", "b", "c"]
    position: tuple[float, float, float]
    history: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class Ping(WireMessage):
    CODE: ClassVar[int] = 1
    sender: str
    receiver: str
    interval: int
    value: float


def _probe(**changes) -> Probe:
    fields = dict(sender="unit_0", receiver="unit_1", interval=3, phase=0.25, count=-2, flag=True, mode="b",
                  position=(1.0, -2.5, 1e-300), history=(0.1, 2.0))
    return Probe(**{**fields, **changes})


def test_the_derived_layout_is_grouped_by_kind_in_declaration_order():
    wire = _probe().to_bytes()
    head = struct.Struct("<2sBB" + "BB" + "HH" + "qq" + "dddd" + "I")
    assert head.unpack_from(wire) == (b"SX", 1, 7, 1, 1, 6, 6, 3, -2, 0.25, 1.0, -2.5, 1e-300, 2)
    assert wire[head.size:] == b"unit_0unit_1" + struct.pack("<2d", 0.1, 2.0)


def test_every_kind_round_trips_through_bytes_and_dicts():
    messages = MessageSet((Probe, Ping))
    for message in (_probe(), _probe(history=(), mode="c", flag=False), Ping("unit_2", "unit_1", 0, 1 / 3)):
        assert messages.from_bytes(message.to_bytes()) == message
        assert messages.from_dict(message.to_dict()) == message


def test_values_are_normalised_and_checked_when_built():
    message = _probe(phase=1, position=[1, 2, 3])
    assert type(message.phase) is float and message.position == (1.0, 2.0, 3.0)
    for changes, reason in [
        ({"sender": 1}, "sender must be str"), ({"count": 1.0}, "count must be an int"),
        ({"flag": 1}, "flag must be a bool"), ({"mode": "d"}, "mode must be one of"),
        ({"phase": "0.5"}, "phase must be a number"), ({"position": (1.0, 2.0)}, "must hold 3 floats"),
        ({"history": (1.0, True)}, "history must be a sequence of numbers"),
        ({"phase": float("nan")}, "non-finite"), ({"history": (float("inf"),)}, "non-finite"),
        ({"history": {0.5: 1.0}}, "history must be a sequence of numbers"),  # a dict's keys are floats too
        ({"history": 0.5}, "history must be a sequence of numbers"), ({"position": "abc"}, "position must be"),
    ]:
        with pytest.raises(MessageError, match=reason):
            _probe(**changes)
    assert _probe(history=(x for x in (0.5, 1.0)), position=np.array([1.0, 2.0, 3.0])).history == (0.5, 1.0)


@pytest.mark.parametrize(("offset", "value", "reason"), [(0, ord("Z"), "magic"), (3, 9, "unknown message type code"),
                                                         (4, 2, "flag flag 2"), (5, 3, "mode code 3")])
def test_corrupt_bytes_are_refused_with_the_reason(offset, value, reason):
    wire = bytearray(_probe().to_bytes())
    wire[offset] = value
    with pytest.raises(MessageError, match=reason):
        MessageSet((Probe,)).from_bytes(bytes(wire))


def test_a_set_decodes_only_its_own_types():
    with pytest.raises(MessageError, match=r"unknown message type code 7; allowed: \[1, 2\]"):
        SELFEX_MESSAGES.from_bytes(_probe().to_bytes())
    with pytest.raises(MessageError, match="unknown message type 'Probe'"):
        SELFEX_MESSAGES.from_dict(_probe().to_dict())


def test_a_log_line_gives_arrays_as_lists_and_a_set_equals_only_a_set_of_the_same_types():
    line = _probe().to_dict()
    for field in ("position", "history"):
        with pytest.raises(MessageError, match=f"Probe.{field} must be a list of numbers"):
            MessageSet((Probe,)).from_dict({**line, field: tuple(line[field])})
    assert MessageSet((Probe, Ping)) == MessageSet((Probe, Ping)) != MessageSet((Ping,))
    assert MessageSet((Ping,)) != (Ping,)
    assert MessageSet(()).describe() == "none" and repr(MessageSet((Ping,))) == "MessageSet(Ping (1))"
    assert MessageSet((Ping,)).round_name(0) is None and SELFEX_MESSAGES.round_name(1) == "amounts"


def _declare(annotations: dict, code: int = 3, frozen: bool = True, max_bytes: object = 1024) -> type:
    namespace = {"__annotations__": {"CODE": "ClassVar[int]", "MAX_BYTES": "ClassVar[int]", **annotations},
                 "CODE": code, "MAX_BYTES": max_bytes}
    cls = type("Bad", (WireMessage,), namespace)
    return dataclass(frozen=frozen, slots=True)(cls)


@pytest.mark.parametrize(("annotations", "kwargs", "reason"), [
    ({"sender": str, "receiver": str, "interval": int, "data": list}, {}, "Bad.data: a message field must be"),
    ({"sender": str, "receiver": str, "interval": int, "data": dict[str, float]}, {}, "a message field must be"),
    ({"sender": str, "receiver": str}, {}, "Bad needs the field interval: int$"),
    ({"sender": str, "interval": int}, {}, "Bad needs the field receiver: str$"),
    ({"sender": str, "receiver": str, "interval": int, "round": str}, {}, "round must be a Literal"),
    ({"sender": str, "receiver": str, "interval": int}, {"code": 0}, "CODE must be an int in 1..255"),
    ({"sender": str, "receiver": str, "interval": int}, {"frozen": False}, "must be a frozen dataclass"),
    ({"sender": str, "receiver": str, "interval": int}, {"max_bytes": 15},
     "Bad.MAX_BYTES must be an int of at least its 16-byte header, got 15"),
    ({"sender": str, "receiver": str, "interval": int}, {"max_bytes": 64.0}, "MAX_BYTES must be an int"),
    ({"sender": str, "receiver": str, "interval": int, "data": tuple[int, int]}, {}, "Bad.data: a message field must"),
    ({"sender": str, "receiver": str, "interval": int, "data": tuple[str, ...]}, {}, "Bad.data: a message field must"),
])
def test_a_type_that_breaks_a_rule_is_refused_with_the_rule(annotations, kwargs, reason):
    with pytest.raises(MessageError, match=reason):
        MessageSet((_declare(annotations, **kwargs),))


def test_only_a_frozen_dataclass_subclassing_wire_message_is_a_type_and_its_bound_may_be_its_header():
    @dataclass(frozen=True, slots=True)
    class Plain:  # a dataclass, not a WireMessage
        CODE: ClassVar[int] = 4
        sender: str
        receiver: str
        interval: int

    class Undecorated(WireMessage):  # a WireMessage, not a dataclass
        CODE: ClassVar[int] = 5

    for cls in (Plain, Undecorated):
        with pytest.raises(MessageError, match=f"{cls.__name__} is not a dataclass subclassing WireMessage"):
            MessageSet((cls,))
    tight = _declare({"sender": str, "receiver": str, "interval": int}, max_bytes=16)  # exactly its header
    assert MessageSet((tight,)).from_bytes(tight("", "", 0).to_bytes()) == tight("", "", 0)


def test_a_literal_holds_at_most_255_names():
    names = [f"n{i}" for i in range(256)]
    wide = _declare({"sender": str, "receiver": str, "interval": int, "mode": Literal[tuple(names[:255])]})
    last = wide("unit_0", "unit_1", 0, "n254")
    assert MessageSet((wide,)).from_bytes(last.to_bytes()) == last  # index 254 in its u8
    with pytest.raises(MessageError, match="Bad.mode: a message field must be"):
        MessageSet((_declare({"sender": str, "receiver": str, "interval": int, "mode": Literal[tuple(names)]}),))


def test_a_set_refuses_shared_codes_and_mixed_rounds():
    with pytest.raises(MessageError, match="distinct codes"):
        MessageSet((Ping, Stimulation))
    with pytest.raises(MessageError, match="round field or none"):
        MessageSet((Probe, Stimulation))
    assert SELFEX_MESSAGES.rounds == ("signal", "amounts") and MessageSet((Probe, Ping)).rounds == ()


def test_the_bus_enforces_the_declared_set_and_receives_without_rounds():
    async def main():
        bus = MessageBus(["unit_0", "unit_1", "unit_2"], messages=MessageSet((Ping,)), record=True)
        a, b, c = (bus.mailbox(f"unit_{i}") for i in range(3))
        await a.send(Ping("unit_0", "unit_1", 0, 0.5))
        await c.send(Ping("unit_2", "unit_1", 0, 1.5))
        got = await b.receive(0)  # one message per neighbour, the only round
        with pytest.raises(MessageError, match=r"refused a Stimulation; only the declared message types \(Ping \(1\)"):
            await a.send(Stimulation("unit_0", "unit_1", 1, "signal"))
        with pytest.raises(TopologyError, match="not a chain neighbour"):
            await a.send(Ping("unit_0", "unit_2", 1, 0.0))
        with pytest.raises(MessageError, match=r"round must be one of \(None,\)"):
            await b.receive(1, "signal")
        return got, bus
    got, bus = asyncio.run(main())
    assert [m.value for m in got] == [0.5, 1.5]
    assert bus.counts() == {"messages": 2, "Ping": 2}
    assert len(bus.refused()) == 2 and "Stimulation" in bus.refused()[0]


@dataclass(frozen=True, slots=True)
class Tight(WireMessage):
    CODE: ClassVar[int] = 2
    MAX_BYTES: ClassVar[int] = 56
    sender: str
    receiver: str
    interval: int
    values: tuple[float, ...]


def test_the_bus_refuses_a_message_over_its_types_bound_naming_type_size_and_bound():
    header = len(Tight("unit_0", "unit_1", 0, ()).to_bytes())  # a 20-byte header and two 6-byte ids
    async def main():
        bus = MessageBus(["unit_0", "unit_1"], messages=MessageSet((Tight,)), record=True)
        a, b = bus.mailbox("unit_0"), bus.mailbox("unit_1")
        await a.send(Tight("unit_0", "unit_1", 0, (1.0, 2.0, 3.0)))  # 32 + 3 * 8 bytes: exactly the bound
        with pytest.raises(MessageError, match=(r"unit_0 -> 'unit_1': refused a Tight of 64 bytes, more than "
                                                r"Tight\.MAX_BYTES = 56; send what the neighbour needs")):
            await a.send(Tight("unit_0", "unit_1", 1, (1.0, 2.0, 3.0, 4.0)))
        return await b.receive(0), bus
    got, bus = asyncio.run(main())
    assert header == 32 and len(got) == 1 and bus.counts()["messages"] == 1 and "64 bytes" in bus.refused()[0]


def test_a_type_without_a_bound_gets_the_default_and_selfex_fits_many_antibodies():
    from selfex_marl.messaging.schema import DEFAULT_MAX_BYTES, message_format

    assert message_format(Ping).max_bytes == DEFAULT_MAX_BYTES == 1024
    amounts = Stimulation("unit_10", "unit_11", 0, "amounts", amounts=(0.5,) * 8000)
    assert len(amounts.to_bytes()) <= message_format(Stimulation).max_bytes == 1 << 16
