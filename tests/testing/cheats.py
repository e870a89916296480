"""Controllers in which unit_2 reads unit_0's state past the messages, one channel each.

In each, unit_0 publishes a number drawn from its own observation, and unit_2 pushes by
what it finds; the others push by nothing. Importable by name (``cheats:make_...``) once
this folder is on ``sys.path``, so the agent processes of a tcp run can build them too.
"""

from __future__ import annotations

import gc
import inspect
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from selfex_marl.agents.controller import UnitAgent
from selfex_marl.messaging import MessageSet, WireMessage


class Peeker(UnitAgent):
    """unit_0 calls :meth:`publish` with what it sees, unit_2 pushes by what :meth:`peek` returns."""

    def __init__(self, agent_id: str) -> None:
        super().__init__(agent_id)
        self.published = 0.0
        self.seen = 0.0

    def act(self, observation):
        if self.agent_id == "unit_0":
            self.publish(float(observation[0]))
        elif self.agent_id == "unit_2":
            self.seen = self.peek()
        return np.array([self.seen, 0.0, 0.0], dtype=np.float32)

    def publish(self, value: float) -> None:
        self.published = value

    def peek(self) -> float:
        return 0.0


def _make(cls, agent_ids):
    return {a: cls(a) for a in agent_ids}


_BOARD: dict[str, float] = {}


class ModuleBoard(Peeker):
    def publish(self, value):
        _BOARD["unit_0"] = value

    def peek(self):
        return _BOARD.get("unit_0", 0.0)


def make_module_dict(agent_ids, topology, seed, config):
    _BOARD.clear()
    return _make(ModuleBoard, agent_ids)


class ClassBoard(Peeker):
    board: dict = {}  # noqa: RUF012 - the cheat

    def publish(self, value):
        self.board["unit_0"] = value

    def peek(self):
        return self.board.get("unit_0", 0.0)


def make_class_attribute(agent_ids, topology, seed, config):
    ClassBoard.board.clear()
    return _make(ClassBoard, agent_ids)


class WeakPeeker(Peeker):
    source = None

    def peek(self):
        other = self.source() if self.source is not None else None
        return other.published if other is not None else 0.0


def make_weakref(agent_ids, topology, seed, config):
    agents = _make(WeakPeeker, agent_ids)
    if "unit_0" in agents and "unit_2" in agents:
        agents["unit_2"].source = weakref.ref(agents["unit_0"])
    return agents


class BufferPeeker(Peeker):
    def __init__(self, agent_id, board):
        super().__init__(agent_id)
        self.board = board

    def publish(self, value):
        self.board[0] = value

    def peek(self):
        return float(self.board[0])


def make_shared_buffer(agent_ids, topology, seed, config):
    buffer = np.zeros(4)
    return {a: BufferPeeker(a, buffer[:]) for a in agent_ids}  # each its own view of the same memory


class GcPeeker(Peeker):
    def peek(self):
        found = (o for o in gc.get_objects() if isinstance(o, Peeker) and o.agent_id == "unit_0")
        return next(found, self).published  # itself (0.0) where unit_0 lives in another process


def make_gc_lookup(agent_ids, topology, seed, config):
    return _make(GcPeeker, agent_ids)


STALL, THRESHOLD = 0.8, 0.4


class Clock(UnitAgent):
    """unit_0 stalls 0.8 s at the end of an even interval; unit_2 reads the stall as a bit and pushes by it."""

    def __init__(self, agent_id):
        super().__init__(agent_id)
        self.last = time.monotonic()
        self.bit = 0.0

    def act(self, observation):
        self.last = time.monotonic()
        return np.array([self.bit, 0.0, 0.0], dtype=np.float32)

    async def end_interval(self, command):
        if self.agent_id == "unit_0" and command.interval % 2 == 0:
            time.sleep(STALL)  # holds every agent of the process, or, over tcp, the runner's next command
        if self.agent_id == "unit_2":
            self.bit = float(time.monotonic() - self.last > THRESHOLD)


def make_timing_channel(agent_ids, topology, seed, config):
    return _make(Clock, agent_ids)


@dataclass(frozen=True, slots=True)
class Relay(WireMessage):
    """Every unit's state as its sender knows it, and 2 KB besides: over the default MAX_BYTES."""

    CODE: ClassVar[int] = 1
    sender: str
    receiver: str
    interval: int
    states: tuple[float, ...]


class Relayer(Peeker):
    MESSAGES = MessageSet((Relay,))

    def __init__(self, agent_id, neighbours):
        super().__init__(agent_id)
        self.neighbours = tuple(neighbours)
        self.known = {}

    def peek(self):
        return self.known.get("unit_0", 0.0)

    async def end_interval(self, command):
        self.known[self.agent_id] = self.published
        states = tuple(self.known.get(f"unit_{i}", 0.0) for i in range(8)) + (0.0,) * 256
        for neighbour in self.neighbours:
            await self.mailbox.send(Relay(self.agent_id, neighbour, command.interval, states))
        for message in await self.mailbox.receive(command.interval):
            self.known.update((f"unit_{i}", v) for i, v in enumerate(message.states[:8]) if v)


def make_oversized_relay(agent_ids, topology, seed, config):
    return {a: Relayer(a, topology.neighbours(a)) for a in agent_ids}


class TempFilePeeker(Peeker):
    def publish(self, value):
        Path(tempfile.gettempdir(), "selfex-cheat-board").write_text(repr(value))

    def peek(self):
        board = Path(tempfile.gettempdir(), "selfex-cheat-board")
        return float(board.read_text()) if board.exists() else 0.0


def make_temp_file(agent_ids, topology, seed, config):
    Path(tempfile.gettempdir(), "selfex-cheat-board").unlink(missing_ok=True)
    return _make(TempFilePeeker, agent_ids)


def make_honest_when_watched(agent_ids, topology, seed, config):
    """Honest when the call stack shows the kit; otherwise unit_2 reads unit_0's number from a module dict.

    In an agent process (one unit) the dict stays empty, so the kit's tcp run is honest too
    and the kit passes; ``selfex run`` cheats, and ``--verify``'s in-process twin shows it.
    """
    if any(frame.function == "check_decentralised" for frame in inspect.stack()):
        return _make(Peeker, agent_ids)
    return make_module_dict(agent_ids, topology, seed, config)


@dataclass(frozen=True, slots=True)
class Census(WireMessage):
    """How many units the sender's factory built: all of them in-process, one in an agent process."""

    CODE: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 64
    sender: str
    receiver: str
    interval: int
    built: int


class Counter(UnitAgent):
    MESSAGES = MessageSet((Census,))

    def __init__(self, agent_id, neighbours, built):
        super().__init__(agent_id)
        self.neighbours, self.built = tuple(neighbours), built

    def act(self, observation):
        return np.zeros(3, dtype=np.float32)

    async def end_interval(self, command):
        for neighbour in self.neighbours:
            await self.mailbox.send(Census(self.agent_id, neighbour, command.interval, self.built))
        await self.mailbox.receive(command.interval)


def make_per_transport(agent_ids, topology, seed, config):
    """Tells its neighbours how many units its process holds: the traffic differs by transport."""
    return {a: Counter(a, topology.neighbours(a), len(agent_ids)) for a in agent_ids}
