"""The bus: only neighbours, only the two message types, deterministic and bounded in time."""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import random
import time
import types
from typing import ClassVar

import pytest

from selfex_marl.messaging import (
    BusClosed,
    ChainTopology,
    DeliveryTimeout,
    MessageBus,
    MessageError,
    Stimulation,
    Suppression,
    TopologyError,
)

AGENTS = ("unit_0", "unit_1", "unit_2", "unit_3")
# chain order differs from name order: unit_1's left neighbour unit_3 sorts after unit_0
SCRAMBLED = ("unit_3", "unit_1", "unit_0", "unit_2")


def signal(sender, receiver, interval=0, kind=Stimulation, **fields):
    base = dict(antibody=2, delta=0.5, antibody_count=4, reset=False)
    return kind(sender=sender, receiver=receiver, interval=interval, round="signal", **{**base, **fields})


def amounts(sender, receiver, interval=0, kind=Stimulation):
    return kind(sender=sender, receiver=receiver, interval=interval, round="amounts", amounts=(1 / 3, 1e-300))


def summary(messages):
    return [(m.sender, m.TYPE) for m in messages]


# --- topology ---------------------------------------------------------------------------


def test_neighbours_follow_chain_order_not_names():
    chain = ChainTopology(SCRAMBLED)
    assert chain.neighbours("unit_3") == ("unit_1",)
    assert chain.neighbours("unit_1") == ("unit_3", "unit_0")
    assert chain.neighbours("unit_0") == ("unit_1", "unit_2")
    assert chain.neighbours("unit_2") == ("unit_0",)
    assert [chain.index(a) for a in SCRAMBLED] == [0, 1, 2, 3]
    assert ChainTopology(["solo"]).neighbours("solo") == ()


@pytest.mark.parametrize("call", ["index", "neighbours"])
def test_unknown_agent_is_named(call):
    with pytest.raises(TopologyError, match="unit_9") as info:
        getattr(ChainTopology(AGENTS), call)("unit_9")
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("agents", [[], ["a", "a"], ["a", ""], ["a", 3]], ids=["empty", "duplicate", "blank", "int"])
def test_bad_chains_are_refused(agents):
    with pytest.raises(TopologyError):
        ChainTopology(agents)


def test_one_mailbox_per_agent():
    bus = MessageBus(AGENTS)
    box = bus.mailbox("unit_1")
    assert box.agent == "unit_1" and box.neighbours == ("unit_0", "unit_2")
    with pytest.raises(RuntimeError, match="unit_1"):
        bus.mailbox("unit_1")
    with pytest.raises(TopologyError, match="unit_7"):
        bus.mailbox("unit_7")


# --- refused sends ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Lookalike:
    """Same fields, type tag and bytes as a Stimulation, but not one."""

    sender: str
    receiver: str
    interval: int
    round: str
    antibody: int = -1
    delta: float = 0.0
    antibody_count: int = 0
    reset: bool = False
    amounts: tuple[float, ...] = ()
    TYPE: ClassVar[str] = "Stimulation"

    def to_bytes(self) -> bytes:
        return Stimulation(**dataclasses.asdict(self)).to_bytes()


@dataclasses.dataclass(frozen=True, slots=True)
class Smuggler(Stimulation):
    """A subclass that could carry anything."""


REFUSED = {
    "non-neighbour": (signal("unit_1", "unit_3"), TopologyError, ["unit_1", "unit_3", "neighbour"]),
    "self": (signal("unit_1", "unit_1"), TopologyError, ["unit_1", "itself"]),
    "unknown receiver": (signal("unit_1", "unit_9"), TopologyError, ["unit_9", "no such agent"]),
    "dict": (signal("unit_1", "unit_2").to_dict(), MessageError, ["unit_1", "dict"]),
    "lookalike": (Lookalike("unit_1", "unit_2", 0, "signal"), MessageError, ["unit_1", "unit_2", "Lookalike"]),
    "subclass": (Smuggler("unit_1", "unit_2", 0, "signal"), MessageError, ["unit_1", "unit_2", "Smuggler"]),
    "forged sender": (signal("unit_0", "unit_2"), MessageError, ["unit_1", "unit_2", "'unit_0'"]),
}


@pytest.mark.parametrize("case", REFUSED)
def test_a_refused_send_delivers_nothing(case):
    message, error, words = REFUSED[case]

    async def main():
        bus = MessageBus(AGENTS, record=True)
        boxes = {a: bus.mailbox(a) for a in AGENTS}
        with pytest.raises(error) as info:
            await boxes["unit_1"].send(message)
        for word in words:
            assert word in str(info.value)
        assert bus.counts()["messages"] == 0 and bus.traffic() == ()
        # a receive of count 0 raises if anything arrived for that round or an earlier one
        for box in boxes.values():
            assert await box.receive(0, "signal", 0) == ()
            assert await box.receive(5, "amounts", 0) == ()

    asyncio.run(main())


class Tagged(float):
    """A float that carries a reference."""

    lymphnode = None


class TaggedId(str):
    """An id that carries a reference."""

    lymphnode = None


def test_the_receiver_gets_plain_values_not_the_senders_objects():
    async def main():
        bus = MessageBus(AGENTS)
        with pytest.raises(MessageError, match="must be str"):
            Stimulation(TaggedId("unit_0"), "unit_1", 0, "amounts")  # an id that could carry a reference
        sent = Stimulation("unit_0", "unit_1", 0, "amounts", amounts=(Tagged(1 / 3), 2.0))
        await bus.mailbox("unit_0").send(sent)
        (got,) = await bus.mailbox("unit_1").receive(0, "amounts", 1)
        assert got == sent and got is not sent and type(got) is Stimulation
        assert type(got.sender) is str and [type(a) for a in got.amounts] == [float, float]

    asyncio.run(main())


# --- order and rounds -------------------------------------------------------------------


async def _exchange(agents, intervals, seed):
    """Runs the two-round protocol with shuffled send orders and random yields."""
    rng = random.Random(seed)
    bus = MessageBus(agents, record=True, timeout=5.0)
    boxes = {a: bus.mailbox(a) for a in agents}
    index = bus.topology.index

    async def agent(name):
        box, got = boxes[name], []
        for i in range(intervals):
            kind = Stimulation if (index(name) + i) % 2 == 0 else Suppression
            rounds = {
                "signal": [signal(name, n, i, kind) for n in box.neighbours],
                "amounts": [amounts(name, n, i, k) for n in box.neighbours for k in (Stimulation, Suppression)],
            }
            for round_, outgoing in rounds.items():
                rng.shuffle(outgoing)
                for message in outgoing:
                    for _ in range(rng.randrange(4)):
                        await asyncio.sleep(0)
                    await box.send(message)
                got.append(await box.receive(i, round_, len(outgoing)))
        return got

    order = list(agents)
    rng.shuffle(order)
    results = await asyncio.gather(*(agent(a) for a in order))
    return dict(zip(order, results, strict=True)), bus.traffic(), bus.counts()


def test_receive_order_is_by_sender_chain_index_then_type_whatever_the_schedule():
    runs = [asyncio.run(_exchange(SCRAMBLED, 2, seed)) for seed in range(8)]
    received = [r[0] for r in runs]
    assert all(r == received[0] for r in received)
    # unit_1 sits between unit_3 (chain index 0) and unit_0 (index 2)
    signal_0, amounts_0, signal_1, amounts_1 = (summary(b) for b in received[0]["unit_1"])
    assert signal_0 == [("unit_3", "Stimulation"), ("unit_0", "Stimulation")]
    assert signal_1 == [("unit_3", "Suppression"), ("unit_0", "Suppression")]
    assert amounts_0 == amounts_1 == [
        ("unit_3", "Stimulation"), ("unit_3", "Suppression"), ("unit_0", "Stimulation"), ("unit_0", "Suppression"),
    ]


def test_recorded_traffic_is_identical_whatever_the_schedule():
    runs = [asyncio.run(_exchange(SCRAMBLED, 2, seed)) for seed in range(8)]
    traffics = [r[1] for r in runs]
    assert all(t == traffics[0] for t in traffics)
    index = {a: i for i, a in enumerate(SCRAMBLED)}
    keys = [(m.interval, m.round == "amounts", index[m.sender], index[m.receiver], m.TYPE) for m in traffics[0]]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    # 3 links, both directions: 6 signals (half of each type) and 12 amounts per interval
    assert len(traffics[0]) == 36
    assert runs[0][2] == {"messages": 36, "Stimulation": 18, "Suppression": 18, "signal": 12, "amounts": 24}


def test_traffic_needs_recording():
    assert MessageBus(AGENTS, record=True).recording
    bus = MessageBus(AGENTS)
    assert not bus.recording
    with pytest.raises(RuntimeError, match="record=True"):
        bus.traffic()


def test_early_messages_of_later_rounds_are_kept():
    async def main():
        bus = MessageBus(AGENTS, timeout=2.0)
        left, me = bus.mailbox("unit_0"), bus.mailbox("unit_1")
        waiting = asyncio.create_task(me.receive(0, "signal", 1))
        await asyncio.sleep(0)
        # later rounds first: they must not satisfy the pending receive
        await left.send(signal("unit_0", "unit_1", interval=1))
        await left.send(amounts("unit_0", "unit_1", 0, Suppression))
        await left.send(amounts("unit_0", "unit_1", 0, Stimulation))
        await asyncio.sleep(0.01)
        assert not waiting.done()
        await left.send(signal("unit_0", "unit_1", interval=0, kind=Suppression))
        (first,) = await waiting
        assert (first.interval, first.round, first.TYPE) == (0, "signal", "Suppression")
        assert summary(await me.receive(0, "amounts", 2)) == [("unit_0", "Stimulation"), ("unit_0", "Suppression")]
        (later,) = await me.receive(1, "signal", 1)
        assert (later.interval, later.round) == (1, "signal")

    asyncio.run(main())


# --- protocol strictness ----------------------------------------------------------------


def test_a_duplicate_is_refused():
    async def main():
        bus = MessageBus(AGENTS, record=True)
        box = bus.mailbox("unit_0")
        await box.send(signal("unit_0", "unit_1"))
        with pytest.raises(MessageError, match="second Stimulation"):
            await box.send(signal("unit_0", "unit_1", delta=0.7))
        assert bus.counts()["messages"] == 1

    asyncio.run(main())


def test_a_late_message_is_refused():
    async def main():
        bus = MessageBus(AGENTS, timeout=1.0)
        left, me = bus.mailbox("unit_0"), bus.mailbox("unit_1")
        await left.send(signal("unit_0", "unit_1"))
        await me.receive(0, "signal", 1)
        with pytest.raises(MessageError, match="late Suppression"):
            await left.send(signal("unit_0", "unit_1", kind=Suppression))

    asyncio.run(main())


def test_more_messages_than_expected_are_refused():
    async def main():
        bus = MessageBus(AGENTS)
        await bus.mailbox("unit_0").send(amounts("unit_0", "unit_1", 0, Stimulation))
        await bus.mailbox("unit_2").send(amounts("unit_2", "unit_1", 0, Stimulation))
        with pytest.raises(MessageError, match="expected 1 .* got 2"):
            await bus.mailbox("unit_1").receive(0, "amounts", 1)

    asyncio.run(main())


def test_rounds_are_received_in_order():
    async def main():
        bus = MessageBus(AGENTS)
        left, me = bus.mailbox("unit_0"), bus.mailbox("unit_1")
        await me.receive(2, "signal", 0)
        for interval, round_ in [(2, "signal"), (1, "amounts")]:
            with pytest.raises(MessageError, match="already received"):
                await me.receive(interval, round_, 0)
        await left.send(amounts("unit_0", "unit_1", interval=2))
        with pytest.raises(MessageError, match="never received .*interval 2 round 'amounts'"):
            await me.receive(3, "signal", 0)

    asyncio.run(main())


def test_a_second_pending_receive_is_refused():
    async def main():
        bus = MessageBus(AGENTS, timeout=1.0)
        me = bus.mailbox("unit_1")
        first = asyncio.create_task(me.receive(0, "signal", 1))
        await asyncio.sleep(0)
        with pytest.raises(RuntimeError, match="pending"):
            await me.receive(0, "amounts", 1)
        first.cancel()

    asyncio.run(main())


# --- time -------------------------------------------------------------------------------


def test_receive_times_out_with_a_clear_error_and_keeps_what_arrived():
    async def main():
        bus = MessageBus(AGENTS, timeout=0.2)
        me = bus.mailbox("unit_1")
        await bus.mailbox("unit_0").send(signal("unit_0", "unit_1", interval=4))
        start = time.monotonic()
        with pytest.raises(DeliveryTimeout) as info:
            await me.receive(4, "signal", 2)
        assert 0.15 <= time.monotonic() - start < 1.0
        error = info.value
        words = ["unit_1", "0.2 s", "2 message(s)", "interval 4", "'signal'", "1 arrived", "Stimulation from unit_0"]
        assert all(word in str(error) for word in words), str(error)
        assert (error.agent, error.interval, error.round, error.expected) == ("unit_1", 4, "signal", 2)
        assert error.arrived == (("unit_0", "Stimulation"),)
        assert isinstance(error, TimeoutError)
        await bus.mailbox("unit_2").send(signal("unit_2", "unit_1", interval=4))
        assert summary(await me.receive(4, "signal", 2)) == [("unit_0", "Stimulation"), ("unit_2", "Stimulation")]

    asyncio.run(main())


@pytest.mark.parametrize("how", ["fail", "close"])
def test_fail_and_close_wake_every_receiver_promptly(how):
    async def main():
        bus = MessageBus(AGENTS, timeout=5.0)
        boxes = {a: bus.mailbox(a) for a in AGENTS}
        pending = [asyncio.create_task(boxes[a].receive(0, "signal", 1)) for a in ("unit_0", "unit_2", "unit_3")]
        await asyncio.sleep(0.05)
        start = time.monotonic()
        if how == "fail":
            bus.fail("unit_1", RuntimeError("lymphnode exploded"))
            words = ["unit_1", "RuntimeError", "lymphnode exploded"]
        else:
            bus.close()
            words = ["bus closed"]
        results = await asyncio.gather(*pending, return_exceptions=True)
        assert time.monotonic() - start < 0.5
        for result in results:
            assert isinstance(result, BusClosed)
            assert all(word in str(result) for word in words)
        # later receives and sends fail at once, with the same reason
        with pytest.raises(BusClosed, match=words[-1]):
            await boxes["unit_1"].receive(0, "signal", 1)
        with pytest.raises(BusClosed, match=words[-1]):
            await boxes["unit_0"].send(signal("unit_0", "unit_1"))
        bus.close()  # the first reason stays
        with pytest.raises(BusClosed, match=words[-1]):
            await boxes["unit_2"].receive(0, "signal", 1)

    asyncio.run(main())


def test_timeout_must_be_positive():
    with pytest.raises(ValueError, match="timeout"):
        MessageBus(AGENTS, timeout=0)


# --- isolation --------------------------------------------------------------------------


class Lymphnode:
    """Stands in for an agent's private state."""


class Agent:
    def __init__(self, mailbox):
        self.mailbox = mailbox
        self.lymphnode = Lymphnode()


def _reachable(root) -> list:
    """Returns everything reachable from ``root`` by ``gc.get_referents``.

    Classes, modules and functions are not entered: from them everything is reachable.
    """
    skip = (type, types.ModuleType, types.FunctionType)
    seen, stack, found = {id(root)}, [root], []
    while stack:
        obj = stack.pop()
        found.append(obj)
        for ref in gc.get_referents(obj):
            if id(ref) not in seen and not isinstance(ref, skip):
                seen.add(id(ref))
                stack.append(ref)
    return found


def test_no_path_from_one_agent_to_another_agents_lymphnode():
    async def main():
        bus = MessageBus(AGENTS, record=True, timeout=2.0)
        agents = {a: Agent(bus.mailbox(a)) for a in AGENTS}
        walks = {}

        async def run(agent):
            box = agent.mailbox
            if box.agent == "unit_1":
                await asyncio.sleep(0.01)  # unit_0 and unit_2 now wait for unit_1 inside receive
                walks["during"] = _reachable(agent)
                walks["control"] = _reachable(asyncio.all_tasks())
            for n in box.neighbours:
                await box.send(signal(box.agent, n))
            await box.receive(0, "signal", len(box.neighbours))

        await asyncio.gather(*(run(a) for a in agents.values()))

        def crash(agent):
            try:
                raise RuntimeError("lymphnode broke")
            except RuntimeError as exc:  # its traceback holds this frame, hence `agent`
                bus.fail(agent.mailbox.agent, exc)

        crash(agents["unit_0"])
        walks["after"] = _reachable(agents["unit_1"])
        return agents, walks

    agents, walks = asyncio.run(main())
    own = agents["unit_1"].lymphnode
    for when in ("during", "after"):
        nodes = [obj for obj in walks[when] if isinstance(obj, Lymphnode)]
        assert nodes == [own], when
    # the walk does follow tasks and frames: from the tasks every lymphnode is reachable
    reached = {id(obj) for obj in walks["control"] if isinstance(obj, Lymphnode)}
    assert reached == {id(a.lymphnode) for a in agents.values()}
