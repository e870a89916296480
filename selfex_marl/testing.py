"""A decentralisation test kit for any controller: ``check_decentralised``.

"Each unit is completely independent — the only shared variable is an analogous to a
biological clock" (the paper). :func:`check_decentralised` runs a controller's factory
(:mod:`selfex_marl.agents.controller`) on a short episode of a small creature and checks:

1. **References** (``"references"``): after the run, walking ``gc.get_referents`` from
   each agent, through weak references, the bases of numpy views and the attributes of
   the classes of what it reaches (not entering modules, code, function globals, nor its
   own mailbox, the sanctioned channel), reaches no other agent, no environment or
   MuJoCo object, and no mutable object another agent reaches too (shared state).
2. **Traffic** (``"traffic"``): every message crossed between chain neighbours, was
   exactly one of the declared types, and the bus refused nothing (not even a send the
   agent caught the error of; a message over its type's ``MAX_BYTES`` is refused).
3. **Round trip** (``"round trip"``): every message seen survives bytes and its log line
   (``to_dict``) unchanged.
4. **Determinism** (``"determinism"``) and **jitter** (``"jitter"``): a second run with
   the same seed, in which every command and every message is delayed by a random 0 to
   ``jitter`` seconds, gives the same result, trajectories, reports and messages, bit for
   bit (a timing channel breaks it); when it does not, a third run without delays tells
   which of the two failed.
6. **Transports** (``"tcp"``, the default ``transport="tcp"``): the run with one process
   per unit gives the in-process run bit for bit (state shared outside messages breaks it).

A failed check raises :class:`DecentralisationError` (an ``AssertionError``, so pytest
shows it as a failed test) saying what the controller did, e.g. ``unit_0 can reach
another agent, unit_1 (OscillatorAgent), via unit_0.peer``; the report of a pass names
the checks that ran and those skipped, and why. In a test::

    from selfex_marl.testing import check_decentralised

    def test_my_controller_is_decentralised():
        check_decentralised("mypackage.controller:make_agents", n_units=3, intervals=3)

On the command line: ``selfex check-decentralised --controller NAME``.
docs/controllers.md, *What the kit cannot catch*, lists the rest.
"""

from __future__ import annotations

import asyncio
import enum
import gc
import json
import random
import sys
import types
import weakref
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, is_dataclass, replace
from typing import Any

import numpy as np

from selfex_marl.agents.controller import ControllerFactory, UnitAgent
from selfex_marl.runtime.registry import Controller, resolve_controller
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.engine import Engine
from selfex_marl.messaging.bus import ChainTopology, Mailbox, MessageBus, Transport
from selfex_marl.messaging.schema import MessageSet, WireMessage
from selfex_marl.runtime.compare import first_difference
from selfex_marl.runtime.pool import InProcessPool
from selfex_marl.runtime.result import EpisodeResult
from selfex_marl.runtime.runner import EpisodeRunner

TRANSPORTS = ("inprocess", "tcp")
_WALK_LIMIT = 500_000
_ATOMS = (str, bytes, int, float, complex, bool, type(None), range, slice, enum.Enum)
_OUTSIDE = frozenset(sys.stdlib_module_names) | {"builtins", "numpy", "mujoco"}
"""Top-level packages whose classes' attributes the walk does not follow."""
JITTER_CAUSE = ("This usually means a timing channel (an agent times the stalls of another), or state shared "
                "outside messages that one agent reads before or after another writes it")
SHARED_STATE = ("This usually means state shared outside messages, which one process per unit does not share: "
                "a module-level variable, a class attribute, an object found through gc or a file")


class DecentralisationError(AssertionError):
    """A controller broke a rule of :func:`check_decentralised`.

    Attributes:
        check: which check failed (``"run"``, ``"references"``, ``"traffic"``, ``"round trip"``,
            ``"determinism"``, ``"jitter"`` or ``"tcp"``).
    """

    def __init__(self, check: str, message: str) -> None:
        super().__init__(f"[{check}] {message}")
        self.check = check


@dataclass
class DecentralisationReport:
    """What :func:`check_decentralised` ran and found (every check passed)."""

    controller: str
    n_units: int
    intervals: int
    transport: str
    checks: list[str] = field(default_factory=list)
    """The checks that ran and passed, in order."""
    skipped: dict[str, str] = field(default_factory=dict)
    """The checks that did not run, each with why."""
    messages: int = 0
    """Messages exchanged in the run."""
    message_types: dict[str, int] = field(default_factory=dict)
    """Messages per type."""
    objects_walked: int = 0
    """Objects reached from all agents by the reference walk."""

    def summary(self) -> str:
        """One line: the controller, what ran, what was seen."""
        kinds = ", ".join(f"{n} {t}" for t, n in self.message_types.items()) or "no messages"
        skipped = "".join(f"; skipped {check}: {why}" for check, why in self.skipped.items())
        return (f"{self.controller}: decentralised ({', '.join(self.checks)}) on {self.n_units} units x "
                f"{self.intervals} intervals; {self.messages} messages ({kinds}); "
                f"{self.objects_walked} objects walked{skipped}")


def check_decentralised(
    factory: ControllerFactory | str, *, n_units: int = 3, intervals: int = 3, transport: str = "tcp",
    seed: int = 0, options: Mapping[str, Any] | None = None, physics: CreatureConfig | None = None,
    name: str | None = None, reply_timeout: float = 30.0, jitter: float = 0.5,
) -> DecentralisationReport:
    """Runs a controller on a short episode and checks that it is decentralised (module docstring).

    Args:
        factory: ``make_agents(agent_ids, topology, seed, options)``, or a controller name
            (a built-in, an entry point, ``module:factory``).
        n_units: units of the creature (at least 3, so that some unit has two neighbours
            and some pair is not neighbours).
        intervals: intervals per run.
        transport: ``"tcp"`` (the default, the strongest check) to also compare with a run
            of one process per unit (the factory must be importable by name there), or
            ``"inprocess"`` to skip that.
        seed: the runs' seed.
        options: the controller's options (its factory's ``options``; JSON-ready for tcp).
        physics: the creature's other settings (``n_units`` and ``max_intervals`` are
            set from the arguments); the defaults when omitted.
        name: the controller's name in the messages (derived from ``factory`` when omitted).
        reply_timeout: seconds the runner waits for every agent's reply to one command.
        jitter: the longest random delay of a command or message in the jitter run, in
            seconds (a timing channel coarser than that survives it); 0 skips the run.

    Returns:
        What ran, what was skipped (and why), and what was seen.

    Raises:
        DecentralisationError: a check failed; the message says what the controller did.
        ValueError: bad arguments, or a factory that does not build one agent per unit.
    """
    if transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
    if not (isinstance(n_units, int) and n_units >= 3):
        raise ValueError(
            f"n_units must be an int >= 3 (a unit with two neighbours, a pair that is not), got {n_units!r}")
    if not (isinstance(intervals, int) and intervals >= 1):
        raise ValueError(f"intervals must be an int >= 1, got {intervals!r}")
    if not (isinstance(jitter, (int, float)) and 0 <= jitter <= 10):
        raise ValueError(f"jitter must be a number of seconds in [0, 10], got {jitter!r}")
    label, make = _resolve(factory, name)
    tcp_name = _importable_name(factory, label) if transport == "tcp" else None
    physics = replace(physics or CreatureConfig(), n_units=n_units, max_intervals=intervals)
    options = Controller(label, make, "checked").prepare(physics, options)  # as the runner does: SelfEx's pre-experiment
    report = DecentralisationReport(label, n_units, intervals, transport)

    first, pool = _run_in_process(make, label, physics, seed, options, reply_timeout)
    if first.failure:
        raise DecentralisationError("run", f"{label}: the run stopped: {first.failure}")
    refused = pool.bus.refused() if pool.bus is not None else ()
    if refused:
        raise DecentralisationError(
            "traffic", f"{label}: the bus refused {len(refused)} send(s); the first: {refused[0]}")
    report.objects_walked = check_references(pool.agents, forbidden=(pool, pool.bus))
    report.checks.append("references")
    messages = pool.bus.messages if pool.bus is not None else MessageSet(())
    check_traffic(first.traffic, ChainTopology(list(pool.agents)), messages)
    report.checks.append("traffic")
    check_round_trip(first.traffic, messages)
    report.checks.append("round trip")
    second, _ = _run_in_process(make, label, physics, seed, options, reply_timeout, jitter=jitter)
    if second.failure and not jitter:
        raise DecentralisationError("determinism", f"{label}: the second run stopped: {second.failure}")
    if second.failure or first_difference(first, second) is not None:
        plain = second if not jitter else _run_in_process(make, label, physics, seed, options, reply_timeout)[0]
        _check_same(first, plain, "determinism", f"{label}: two runs with seed {seed} differ")
        if second.failure:
            raise DecentralisationError("jitter", f"{label}: the run with delays stopped: {second.failure}")
        _check_same(first, second, "jitter", (
            f"{label}: a run with every command and message delayed by a random 0 to {jitter:g} s differs"),
            cause=JITTER_CAUSE)
    report.checks += ["determinism", "jitter"] if jitter else ["determinism"]
    if not jitter:
        report.skipped["jitter"] = "jitter=0"
    if transport == "tcp":
        from selfex_marl.distributed.process_pool import run_controller_tcp  # processes only when asked

        tcp = run_controller_tcp(tcp_name, physics, seed, options,
                                 record_messages=True, reply_timeout=reply_timeout)
        if tcp.failure:
            raise DecentralisationError("tcp", f"{label}: the tcp run stopped: {tcp.failure}")
        _check_same(first, tcp, "tcp", f"{label}: the tcp run differs from the in-process run",
                    cause=SHARED_STATE)
        report.checks.append("tcp")
    else:
        report.skipped["tcp"] = ("transport='inprocess'; state shared outside messages (a module-level variable, "
                                 "an object found through gc) shows only with transport='tcp'")
    report.messages = len(first.traffic)
    for message in first.traffic:
        report.message_types[message.TYPE] = report.message_types.get(message.TYPE, 0) + 1
    report.message_types = dict(sorted(report.message_types.items()))
    return report


def _resolve(factory: ControllerFactory | str, name: str | None) -> tuple[str, ControllerFactory]:
    if isinstance(factory, str):
        return name or factory, resolve_controller(factory).factory
    if not callable(factory):
        raise ValueError(f"factory must be a controller factory or a name, got {type(factory).__name__}")
    return name or getattr(factory, "__qualname__", None) or repr(factory), factory


def _importable_name(factory: ControllerFactory | str, label: str) -> str:
    """A name an agent process can resolve the controller by."""
    if isinstance(factory, str):
        return factory
    module, qualname = getattr(factory, "__module__", None), getattr(factory, "__qualname__", "")
    if not module or module == "__main__" or "<" in qualname:
        raise ValueError(f"{label}: transport='tcp' needs a factory importable by name (a module-level function, "
                         "an entry point, or 'module:factory'); pass its name instead")
    return f"{module}:{qualname}"


def _run_in_process(
    make: ControllerFactory, label: str, physics: CreatureConfig, seed: int, options: dict[str, Any], timeout: float,
    jitter: float = 0.0,
) -> tuple[EpisodeResult, InProcessPool]:
    env = CreatureEnv(physics)
    try:
        pool = InProcessPool.from_factory(make, env.possible_agents, seed, options, record=True, timeout=timeout,
                                          name=label)
        if jitter:
            pool = _Jittered(pool, random.Random(seed), jitter)
        return EpisodeRunner(env, pool, timeout).run(label, seed), pool
    finally:
        env.close()


class _Delayed:
    """Puts each command into ``queue`` after a random delay, in the order given."""

    def __init__(self, queue: Any, delay: Any) -> None:
        self._queue, self._delay, self._due = queue, delay, 0.0

    def put_nowait(self, command: Any) -> None:
        loop = asyncio.get_running_loop()
        self._due = max(self._due, loop.time() + self._delay())
        loop.call_at(self._due, self._queue.put_nowait, command)


class _DelayedLink:
    """An agent's link whose commands arrive late (its replies do not)."""

    def __init__(self, link: Any, delay: Any) -> None:
        self.commands, self.replies = _Delayed(link.commands, delay), link.replies


class _DelayedTransport:
    """Delivers each message after a random delay, without holding up its sender."""

    def __init__(self, inner: Transport, delay: Any) -> None:
        self._inner, self._delay = inner, delay

    def inbox(self, agent: str) -> Any:
        return self._inner.inbox(agent)

    async def deliver(self, message: WireMessage, payload: bytes) -> None:
        asyncio.get_running_loop().call_later(self._delay(), self._put, message, payload)

    def _put(self, message: WireMessage, payload: bytes) -> None:
        try:
            self._inner.inbox(message.receiver).put(message)  # type: ignore[attr-defined]
        except Exception as exc:  # noqa: BLE001 - no caller left to raise to: the receivers learn it
            self._inner.close(f"a delayed {message.TYPE} was refused: {exc}")

    def close(self, reason: str) -> None:
        self._inner.close(reason)


class _Jittered:
    """An in-process pool whose commands and messages arrive after random delays (0 to ``jitter`` s)."""

    def __init__(self, pool: InProcessPool, rng: random.Random, jitter: float) -> None:
        self._pool, self.agents, self.bus = pool, pool.agents, pool.bus
        self._delay = lambda: rng.uniform(0.0, jitter)
        if pool.bus is not None:
            pool.bus.transport = _DelayedTransport(pool.bus.transport, self._delay)

    async def start(self, agents: Any, seed: int) -> Any:
        links = await self._pool.start(agents, seed)
        return {agent: _DelayedLink(link, self._delay) for agent, link in links.items()}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pool, name)


# ----- 1. references ---------------------------------------------------------------------

def _is_mutable(obj: object) -> bool:
    """Whether ``obj`` is state one agent could change and another see."""
    if isinstance(obj, _ATOMS) or isinstance(obj, (tuple, frozenset, WireMessage)):
        return False
    if isinstance(obj, np.ndarray):
        return bool(obj.flags.writeable)
    if isinstance(obj, (types.BuiltinFunctionType, types.FunctionType, types.MethodType, types.CellType)):
        return False
    if is_dataclass(obj) and obj.__dataclass_params__.frozen:  # type: ignore[union-attr]
        return False
    return True


def _children(obj: object) -> Iterator[tuple[str, object]]:
    """The objects ``obj`` refers to, each with how to write the step (``.name``, ``[key]``)."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield f"[{key!r}]", value
            if not isinstance(key, _ATOMS):
                yield f"<key {type(key).__name__}>", key
        return
    if isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            yield f"[{i}]", value
        return
    if isinstance(obj, types.FunctionType):  # its closure and defaults, not its module's globals
        for cell in obj.__closure__ or ():
            try:
                yield f"<closure of {obj.__qualname__}>", cell.cell_contents
            except ValueError:  # an empty cell
                pass
        yield "<defaults>", obj.__defaults__
        yield "<kwdefaults>", obj.__kwdefaults__
        return
    if isinstance(obj, weakref.ref):  # also the values of a WeakValueDictionary, the items of a WeakSet
        yield "<weakref>()", obj()
        return
    if isinstance(obj, np.ndarray) and obj.base is not None:  # a view: what its memory belongs to
        yield ".base", obj.base
    if isinstance(obj, memoryview):
        yield ".obj", obj.obj
    yield from _class_state(type(obj))
    named: set[int] = set()
    if hasattr(obj, "__dict__") and isinstance(getattr(obj, "__dict__", None), dict):
        named.add(id(obj.__dict__))
        for key, value in obj.__dict__.items():
            yield f".{key}", value
    for cls in type(obj).__mro__:
        for slot in cls.__dict__.get("__slots__", ()):
            if slot in ("__dict__", "__weakref__"):
                continue
            try:
                value = object.__getattribute__(obj, slot)
            except AttributeError:
                continue
            named.add(id(value))
            yield f".{slot}", value
    for ref in gc.get_referents(obj):
        if id(ref) not in named:
            yield f"<{type(ref).__name__}>", ref


def _class_state(cls: type) -> Iterator[tuple[str, object]]:
    """The class attributes an instance of ``cls`` sees that are data, not methods or descriptors.

    Classes of the standard library, numpy and MuJoCo are left out, as are dunder names.
    """
    names: set[str] = set()
    for owner in cls.__mro__:
        if owner.__module__.partition(".")[0] in _OUTSIDE:
            continue
        for name, value in vars(owner).items():
            if name in names or name.startswith("__") or name == "_abc_impl" or hasattr(type(value), "__get__"):
                continue
            names.add(name)
            yield f".__class__.{name}", value


def _stop(obj: object) -> bool:
    return isinstance(obj, (types.ModuleType, type, types.CodeType, types.FrameType, Mailbox, MessageSet))


def _walk(root: UnitAgent) -> dict[int, tuple[object, int | None, str]]:
    """Every object reachable from ``root``: id -> (object, parent id, step from the parent)."""
    seen: dict[int, tuple[object, int | None, str]] = {id(root): (root, None, root.agent_id)}
    queue = [root]
    while queue and len(seen) < _WALK_LIMIT:
        next_queue = []
        for obj in queue:
            for step, child in _children(obj):
                if id(child) in seen or _stop(child) or child is None:
                    continue
                seen[id(child)] = (child, id(obj), step)
                next_queue.append(child)
        queue = next_queue
    return seen


def reachable(agent: UnitAgent) -> list[object]:
    """Every object the reference walk reaches from ``agent`` (see the module docstring)."""
    return [obj for obj, _, _ in _walk(agent).values()]


def _path(seen: dict[int, tuple[object, int | None, str]], target: int) -> str:
    steps = []
    node: int | None = target
    while node is not None:
        _, parent, step = seen[node]
        steps.append(step)
        node = parent
    return "".join(reversed(steps))


def _forbidden_kind(obj: object) -> str | None:
    if isinstance(obj, CreatureEnv):
        return "the environment"
    if isinstance(obj, Engine):
        return f"the physics engine ({type(obj).__name__})"
    module = type(obj).__module__ or ""
    if module.startswith(("mujoco", "pybullet")):
        return f"a physics engine's object ({type(obj).__name__})"
    if isinstance(obj, (EpisodeRunner, InProcessPool, MessageBus)):
        return f"the runtime's {type(obj).__name__}"
    return None


def check_references(agents: Mapping[str, UnitAgent], forbidden: tuple[object, ...] = ()) -> int:
    """Checks that no agent reaches another agent, the simulator, or another agent's mutable state.

    Args:
        agents: the agents after a run, by id.
        forbidden: further objects no agent may reach (the pool, the bus).

    Returns:
        How many objects the walk reached from all agents.

    Raises:
        DecentralisationError: ``"references"``, naming the agent, what it reaches and the path.
    """
    walks = {agent_id: _walk(agent) for agent_id, agent in agents.items()}
    by_object = {id(agent): agent_id for agent_id, agent in agents.items()}
    extra = {id(obj) for obj in forbidden if obj is not None}
    for agent_id, seen in walks.items():
        for key, (obj, _, _) in seen.items():
            other = by_object.get(key)
            if other is not None and other != agent_id:
                raise DecentralisationError("references", (
                    f"{agent_id} can reach another agent, {other} ({type(obj).__qualname__}), via {_path(seen, key)}"))
            kind = _forbidden_kind(obj) or ("a runtime object" if key in extra else None)
            if kind is not None:
                raise DecentralisationError("references", f"{agent_id} can reach {kind}, via {_path(seen, key)}")
    owners: dict[int, str] = {}
    for agent_id, seen in walks.items():
        for key, (obj, _, _) in seen.items():
            if key in by_object or not _is_mutable(obj):
                continue
            first = owners.setdefault(key, agent_id)
            if first != agent_id:
                raise DecentralisationError("references", (
                    f"{first} and {agent_id} share state: a mutable {type(obj).__qualname__} that both reach, "
                    f"via {_path(walks[first], key)} and {_path(seen, key)}"))
    return sum(len(seen) for seen in walks.values())


# ----- 2.-3. traffic and round trip ------------------------------------------------------

def check_traffic(traffic: tuple[WireMessage, ...], topology: ChainTopology, messages: MessageSet) -> None:
    """Checks that every message is of a declared type and went between chain neighbours.

    Raises:
        DecentralisationError: ``"traffic"``, naming the message.
    """
    for message in traffic:
        if type(message) not in messages.types:
            raise DecentralisationError("traffic", (
                f"{message.sender} sent a {type(message).__qualname__}, "  # type: ignore[attr-defined]
                f"not one of the declared types "
                f"({messages.describe()})"))
        sender, receiver = message.sender, message.receiver  # type: ignore[attr-defined]
        if receiver not in topology.neighbours(sender):
            raise DecentralisationError("traffic", (
                f"{sender} sent a {message.TYPE} to {receiver}, not a chain neighbour "
                f"(its neighbours: {list(topology.neighbours(sender))})"))


def check_round_trip(traffic: tuple[WireMessage, ...], messages: MessageSet) -> None:
    """Checks that every message survives its bytes and its log line unchanged.

    Raises:
        DecentralisationError: ``"round trip"``, naming the message and what changed.
    """
    for message in traffic:
        for form, back in (("bytes", lambda m: messages.from_bytes(m.to_bytes())),
                           ("log line", lambda m: messages.from_dict(json.loads(json.dumps(m.to_dict()))))):
            try:
                copy = back(message)
            except (ValueError, TypeError) as exc:
                raise DecentralisationError("round trip", f"{message!r} does not survive its {form}: {exc}") from None
            if copy != message or type(copy) is not type(message):
                raise DecentralisationError("round trip", f"{message!r} comes back from its {form} as {copy!r}")


def _check_same(a: EpisodeResult, b: EpisodeResult, check: str, what: str, cause: str = "") -> None:
    differ = first_difference(a, b)
    if differ is not None:
        raise DecentralisationError(check, f"{what}: {differ}" + (f". {cause}" if cause else ""))
