"""The environment's side of a tcp run: a pool of agent processes and their links.

:class:`ProcessPool` is an :class:`~selfex_marl.runtime.pool.AgentPool` whose agents live
in their own processes (:mod:`selfex_marl.distributed.agent_process`); the
:class:`~selfex_marl.runtime.runner.EpisodeRunner` drives it exactly as it drives the
in-process pool (reset, one ``Observe`` per phase, one ``EndInterval`` per interval,
deadlines, failures). A link is an :class:`EnvLink` over one TCP connection.

Startup: listen on 127.0.0.1; start one process per unit (each in its own session, so a
Ctrl-C reaches only this process, which then stops them) and write it this run's secret on
its standard input; accept one ``Hello`` per agent only with the proof of that secret
(:mod:`~selfex_marl.distributed.auth`) from the process it started (pid checked too; any
other connection is refused); send each its
``Setup``; wait for every ``Ready``. Each step has a deadline, and an agent process that
exits early or does not connect fails the start with :class:`TcpStartupError` naming it,
after every process was stopped.

Faults: the pool's per-interval hook (:meth:`ProcessPool.begin_interval`) SIGKILLs the
agents an injected fault hits; those, and an agent whose connection is lost, the runner
treats as passive from then on (zero force, no more commands) and the run goes on. An
agent that *reports* a failure, or does not answer in time, ends the run as in-process.

Cleanup: on every way out (the end, an error, Ctrl-C) the live agents get ``Stop``; those
not gone within ``stop_timeout`` get SIGTERM, then SIGKILL, to their process group.
Agents also exit when the environment's connection ends, and on Linux are killed by the
kernel if this process dies (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from selfex_marl.agents.controller import build_agents
from selfex_marl.agents.link import Failure, Stop
from selfex_marl.runtime.registry import resolve_controller
from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.auth import hello_proof, matches, new_secret, write_secret
from selfex_marl.distributed.connection import (
    FrameConnection,
    FutureQueue,
    RefusalLog,
    accept_handshake,
    stderr_line,
)
from selfex_marl.distributed.faults import Fault, check_faults
from selfex_marl.distributed.handshake import greeting
from selfex_marl.distributed.tcp_transport import HOST
from selfex_marl.distributed.tls import Tls, tls_config
from selfex_marl.distributed import tls_transport
from selfex_marl.distributed.wire import (
    Hello,
    format_address,
    Ready,
    ReportEnvelope,
    Setup,
    WireError,
    decode_to_env,
    encode,
)
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.messaging.bus import ChainTopology, traffic_order
from selfex_marl.messaging.framing import DEFAULT_MAX_SIZE
from selfex_marl.messaging.messages import SELFEX_MESSAGES, Message, MessageError
from selfex_marl.messaging.schema import NO_MESSAGES, MessageSet
from selfex_marl.runtime.observer import EpisodeObserver
from selfex_marl.runtime.pool import AgentLost
from selfex_marl.runtime.result import EpisodeResult
from selfex_marl.runtime.runner import EpisodeRunner

_POLL = 0.01  # s between two looks at a process that should exit


class TcpStartupError(ConnectionError):
    """The agent processes could not all be started, connected and linked in time."""


class _CommandSink:
    """``put_nowait`` of a queue, writing the command to the agent's connection at once."""

    def __init__(self, connection: FrameConnection, on_command: Callable[[Any], None]) -> None:
        self._connection, self._on_command = connection, on_command

    def put_nowait(self, command: Any) -> None:
        self._connection.write(encode(command))
        self._on_command(command)


class EnvLink:
    """The environment's end of one agent's link: ``commands.put_nowait`` and ``replies.get``.

    Each frame from the agent is decoded as it arrives. Replies go to :attr:`replies`; an
    interval report's annotations (messages sent, neighbours dropped) go to ``on_report``.
    A frame that is malformed or of an unknown kind is refused (logged) and skipped; one
    that desynchronises the stream (oversized, truncated), no frame for the connection's
    idle timeout, no reply within :meth:`answer_within`'s bound, or the end of the stream,
    ends the link with a :class:`~selfex_marl.runtime.pool.AgentLost` in :attr:`replies`.
    """

    def __init__(
        self, agent: str, connection: FrameConnection, *, on_report: Callable[[str, ReportEnvelope], None],
        log: Callable[[str], None], messages: MessageSet = SELFEX_MESSAGES,
    ) -> None:
        self._messages = messages
        self.agent = agent
        self.commands = _CommandSink(connection, self._on_command)
        self.replies = FutureQueue()
        self._reply_within: float | None = None
        self._reply_deadline: asyncio.TimerHandle | None = None
        self._refuse = RefusalLog(log)
        self.errors = self._refuse.lines
        self.connection, self._on_report = connection, on_report
        connection.set_handlers(self._on_frame, self._on_end)

    def answer_within(self, seconds: float) -> None:
        """From now on the agent is lost when it leaves a command unanswered for ``seconds``.

        Only while it owes a reply: an agent that answered everything and waits for the
        next command (while the environment waits for another agent) is not silent.
        """
        self._reply_within = seconds

    def _on_command(self, command: Any) -> None:
        if self._reply_within is not None and not isinstance(command, Stop) and self._reply_deadline is None:
            self._reply_deadline = asyncio.get_running_loop().call_later(
                self._reply_within, self.connection.abort, f"no reply within {self._reply_within:g} s")

    def _on_frame(self, payload: bytes) -> None:
        if self._reply_deadline is not None:  # every frame from an agent is a reply
            self._reply_deadline.cancel()
            self._reply_deadline = None
        try:
            reply = decode_to_env(payload, self._messages)
            if isinstance(reply, Hello):
                raise WireError("a second Hello")
            if isinstance(reply, Failure) and reply.agent != self.agent:
                raise WireError(f"a Failure naming {reply.agent!r}")
        except (MessageError, ValueError, RecursionError) as exc:  # the stream is at a frame boundary
            self._refuse(f"environment: refused a frame from {self.agent}: {exc}")
            return
        if isinstance(reply, ReportEnvelope):
            self._on_report(self.agent, reply)
            reply = reply.report
        self.replies.put_nowait(reply)

    def _on_end(self, reason: str) -> None:
        if self._reply_deadline is not None:
            self._reply_deadline.cancel()
        if self.connection.bad_frame is not None:
            self._refuse(f"environment: refused a frame from {self.agent}: {reason}; closing its link")
        self.replies.put_nowait(AgentLost(self.agent, reason))

    def close(self) -> None:
        """Closes the connection."""
        self.connection.close()


class AgentProcesses:
    """The agent processes of one run, each in its own session (process group) and with its own
    temporary directory (``TMPDIR``), removed when the processes are.

    Args:
        commands: agent id -> the command line that starts it.
    """

    def __init__(self, commands: dict[str, list[str]], secret: bytes) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self._temp: list[tempfile.TemporaryDirectory[str]] = []
        try:
            for agent, command in commands.items():
                self._temp.append(tempfile.TemporaryDirectory(prefix=f"selfex-{agent}-"))
                own = self._temp[-1].name  # a file one agent leaves in its temporary directory, no other sees
                self.procs[agent] = subprocess.Popen(
                    command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, start_new_session=True,
                    env={**os.environ, "TMPDIR": own, "TEMP": own, "TMP": own},
                )
                try:  # the run's secret, on the one channel no other process can read
                    write_secret(self.procs[agent].stdin, secret)
                except BrokenPipeError:  # it exited already: _await_hellos names it
                    pass
        except BaseException:
            self.kill_all()
            raise

    def exited(self, agent: str) -> int | None:
        """The exit status of ``agent``'s process, or None while it runs."""
        return self.procs[agent].poll()

    def signal(self, agent: str, sig: int) -> None:
        """Sends ``sig`` to ``agent``'s process group (its process and anything it started)."""
        proc = self.procs[agent]
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass

    async def wait(self, agents: Sequence[str], timeout: float) -> list[str]:
        """Waits up to ``timeout`` s for the processes of ``agents`` to exit; returns those still running."""
        deadline = time.monotonic() + timeout
        running = [a for a in agents if self.exited(a) is None]
        while running and time.monotonic() < deadline:
            await asyncio.sleep(_POLL)
            running = [a for a in running if self.exited(a) is None]
        return running

    async def kill(self, agent: str, timeout: float = 5.0) -> None:
        """SIGKILLs ``agent``'s process group and waits (bounded) until the process is gone."""
        self.signal(agent, signal.SIGKILL)
        if await self.wait([agent], timeout):
            raise RuntimeError(f"{agent}'s process survived SIGKILL for {timeout:g} s")

    async def shutdown(self, grace: float) -> None:
        """Lets the processes exit for ``grace`` s, then SIGTERM, then SIGKILL."""
        running = await self.wait(list(self.procs), grace)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for agent in running:
                self.signal(agent, sig)
            running = await self.wait(running, 2.0)
        self.kill_all()

    def kill_all(self) -> None:
        """SIGKILLs and reaps every process still running (synchronous: the last resort)."""
        for agent, proc in self.procs.items():
            if proc.poll() is None:
                self.signal(agent, signal.SIGKILL)
                try:
                    proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    stderr_line(f"environment: {agent} (pid {proc.pid}) survived SIGKILL")
        for directory in self._temp:
            directory.cleanup()

    def alive(self) -> list[int]:
        """Pids of the processes still running."""
        return [proc.pid for proc in self.procs.values() if proc.poll() is None]


def agent_command(agent: str, *, env_port: int, controller: str, connect_timeout: float, idle_timeout: float,
                  max_frame: int, tls: bool = False) -> list[str]:
    """The command line that starts one agent process (the rest of the run comes in its ``Setup``;
    ``tls``: every connection of it over TLS)."""
    return [
        sys.executable, "-m", "selfex_marl.distributed.agent_process", "--env-port", str(env_port),
        "--agent", agent, "--controller", controller, "--connect-timeout", repr(connect_timeout),
        "--idle-timeout", repr(idle_timeout), "--max-frame", str(max_frame), "--parent-pid", str(os.getpid()),
        *(["--tls"] if tls else []),
    ]


@dataclass(frozen=True)
class Listen:
    """Where a run whose units join from other hosts listens, and what they must prove and encrypt with."""

    address: tuple[str, int]
    """The environment's address, ``(host, port)``."""
    secret: bytes
    """The secret every unit holds (:func:`~selfex_marl.distributed.auth.read_secret_file`)."""
    tls: Tls
    """The environment's certificate (every connection of such a run is TLS)."""
    unit_timeout: float = 15.0
    """Seconds a unit may leave a command unanswered once the run started (before: its link
    silent, from the last ``Hello`` to its ``Ready``) before it is lost (passive from then
    on; keep it below the runner's ``reply_timeout``, above ``neighbour_timeout``)."""


class ProcessPool:
    """An :class:`~selfex_marl.runtime.pool.AgentPool` of one agent process per unit, over TCP on 127.0.0.1.

    Each process builds its own unit with the controller's factory
    (:mod:`selfex_marl.distributed.agent_process`). Before starting them, the pool calls
    the factory once here for every unit, to refuse a broken controller early and to
    learn the message types the agents declared (it decodes their reports with them);
    those agents are dropped at once.

    Args:
        controller: the controller's name (:func:`~selfex_marl.runtime.registry.resolve_controller`).
        options: the controller's options, JSON-ready (it crosses to every process).
        record: collect every message for :attr:`EpisodeResult.traffic`.
        faults: faults to inject, checked against the run by
            :func:`~selfex_marl.distributed.faults.check_faults`.
        neighbour_timeout: seconds a neighbour's link may carry nothing (no message, no
            ``KeepAlive``) while an agent waits for its messages before the agent drops
            that neighbour; keep it below the runner's ``reply_timeout``.
        connect_timeout: seconds for every agent to connect, and again to link up.
        handshake_timeout: seconds a new connection has to send its ``Hello``.
        idle_timeout: seconds a link may carry nothing before it counts as lost.
        stop_timeout: seconds the agents get to exit after ``Stop`` before SIGTERM / SIGKILL.
        max_frame: largest accepted frame payload, bytes.
        command_for: agent id, unit index, env port -> its command line; replaces
            :func:`agent_command` (tests use it to start a peer that never connects).
        on_listening: called with the environment's port once it listens (tests).
        log: where refusals, losses and passive agents are reported, one line each (stderr).
        listen: wait for units that join (``selfex unit --join``) at this address instead of
            starting processes (no ``faults`` then: the environment cannot kill them).
        tls: the processes it starts, on 127.0.0.1, connect over TLS too (each side makes its
            own certificate, as a run whose units join does): what TLS alone costs on one
            machine (``benchmarks/bench_tcp.py``). A run with ``listen`` is always TLS.
    """

    def __init__(
        self, controller: str = "selfex", options: Mapping[str, Any] | None = None, *,
        record: bool = False, faults: Sequence[Fault] = (), neighbour_timeout: float = 5.0,
        connect_timeout: float = 30.0, handshake_timeout: float = 5.0, idle_timeout: float = 300.0,
        stop_timeout: float = 3.0, max_frame: int = DEFAULT_MAX_SIZE,
        command_for: Callable[[str, int, int], list[str]] | None = None,
        on_listening: Callable[[int], None] | None = None, log: Callable[[str], None] = stderr_line,
        listen: Listen | None = None, tls: bool = False,
    ) -> None:
        if listen is not None and faults:
            raise ValueError("--inject-fault needs the units spawned by the run: drop --listen")
        self.listen = listen
        self.tls = tls or listen is not None
        self._tls: Tls | None = None if listen is None else listen.tls
        self.controller = controller
        self.options = dict(options or {})
        try:
            json.dumps(self.options)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"the options of controller {controller!r} must be JSON-ready for tcp: {exc}") from None
        self.messages = NO_MESSAGES
        """The message types the agents declared (known once :meth:`start` built them)."""
        self.record = record
        self.faults = tuple(faults)
        self.neighbour_timeout, self.connect_timeout = neighbour_timeout, connect_timeout
        self.handshake_timeout = handshake_timeout
        self.idle_timeout, self.stop_timeout, self.max_frame = idle_timeout, stop_timeout, max_frame
        self._command_for, self._on_listening, self.log = command_for, on_listening, log
        self._refuse = RefusalLog(log)
        self.errors = self._refuse.lines
        """Refused connections and frames, as text."""
        self.processes: AgentProcesses | None = None
        self._secret = b""
        self._links: dict[str, EnvLink] = {}
        self._hellos: dict[str, asyncio.Future[Hello]] = {}
        self._traffic: list[Message] = []
        self._events: list[dict[str, Any]] = []
        self._topology: ChainTopology | None = None

    # ----- startup ----------------------------------------------------------------------

    async def start(self, agents: Sequence[str], seed: int) -> dict[str, EnvLink]:
        """Starts the processes, accepts their Hellos, sends each its Setup, waits for every Ready.

        Raises:
            TcpStartupError: naming the agent that could not be started, connected or linked
                (every process is stopped first).
        """
        loop = asyncio.get_running_loop()
        self._topology = ChainTopology(agents)
        factory = resolve_controller(self.controller).factory
        _, self.messages = build_agents(factory, self._topology.agents, self._topology, seed, self.options,
                                        name=f"controller {self.controller!r}")
        self._links, self._traffic, self._events, self.processes = {}, [], [], None
        # spawned: a new secret every run, so a proof from another run is worthless
        self._secret = new_secret() if self.listen is None else self.listen.secret
        self._hellos = {a: loop.create_future() for a in agents}
        if self.tls and self._tls is None:
            self._tls = tls_config(HOST)
        address = (HOST, 0) if self.listen is None else self.listen.address
        server = await tls_transport.listen(self._accepted, *address,
                                            None if self._tls is None else self._tls.server, self.handshake_timeout)
        try:
            port = server.sockets[0].getsockname()[1]
            if self._on_listening is not None:
                self._on_listening(port)
            if self.listen is None:
                self.processes = AgentProcesses({a: self._command(a, i, port) for i, a in enumerate(agents)},
                                                self._secret)
            else:
                self.log(f"environment: waiting {self.connect_timeout:g} s for {agents[0]}..{agents[-1]} to join at "
                         f"{format_address((self.listen.address[0], port))} (TLS)")
            hellos = await self._await_hellos()
            server.close()
            if self.listen is not None:  # the wait for the others is over: a silent unit is now a lost one
                for link in self._links.values():
                    link.connection.set_idle_timeout(self.listen.unit_timeout)
            for agent in agents:
                peers = {nb: (hellos[nb].host, hellos[nb].port) for nb in self._topology.neighbours(agent)}
                self._links[agent].commands.put_nowait(Setup(
                    tuple(agents), peers, seed, self.options, self.record, self.neighbour_timeout))
            await self._await_ready()
            if self.listen is not None:  # the run starts: a unit is lost when it does not answer
                for link in self._links.values():
                    link.connection.set_idle_timeout(self.idle_timeout)
                    link.answer_within(self.listen.unit_timeout)
        except BaseException as exc:
            server.close()
            await self._shutdown(grace=0.0)  # nobody was told to stop: no point waiting
            self.close()
            if isinstance(exc, TimeoutError):
                raise TcpStartupError(str(exc)) from None
            raise
        return self._links

    def _command(self, agent: str, unit: int, port: int) -> list[str]:
        if self._command_for is not None:
            return self._command_for(agent, unit, port)
        return agent_command(agent, env_port=port, controller=self.controller, connect_timeout=self.connect_timeout,
                             idle_timeout=self.idle_timeout, max_frame=self.max_frame, tls=self.tls)

    def _accepted(self) -> FrameConnection:
        """A new connection: greeted with a ``Challenge``, it has ``handshake_timeout`` to answer with
        a Hello of an agent of this run, with the proof of the run's secret over that challenge
        (:mod:`~selfex_marl.distributed.auth`), from the process the run started (when it did)."""
        binding = "" if self._tls is None else self._tls.own_binding
        nonce, challenge = greeting(self._secret, binding)
        connection = FrameConnection(
            max_size=self.max_frame, idle_timeout=self.idle_timeout, greeting=challenge,
            deadline=(self.handshake_timeout, f"no Hello within {self.handshake_timeout:g} s"),
        )

        def on_first(payload: bytes, refuse: Callable[[str], None]) -> None:
            hello = decode_to_env(payload)
            if not isinstance(hello, Hello):
                raise WireError(f"expected Hello, got {type(hello).__name__}")
            future = self._hellos.get(hello.agent)
            if future is None or future.done():
                raise WireError(f"{hello.agent!r} is not an agent of this run, or is connected already")
            proof = hello_proof(self._secret, nonce, binding, hello.agent, hello.pid, hello.host, hello.port)
            if not matches(proof, hello.proof):
                raise WireError(f"a Hello as {hello.agent!r} without proof of this run's secret")
            if hello.controller != self.controller:
                raise WireError(f"{hello.agent!r} runs controller {hello.controller!r}, this run {self.controller!r}")
            if self.listen is None:
                pid = self.processes.procs[hello.agent].pid if self.processes else None
                if hello.pid != pid:
                    raise WireError(f"{hello.agent!r} claims pid {hello.pid}, its process is {pid}")
            else:
                self.log(f"environment: {hello.agent} joined from {format_address(connection.peer[:2])}")
            connection.cancel_deadline()
            self._links[hello.agent] = EnvLink(hello.agent, connection, on_report=self._on_report, log=self._refuse,
                                               messages=self.messages)
            future.set_result(hello)

        accept_handshake(connection, who="environment", on_first=on_first, report=self._refuse)
        return connection

    async def _await_hellos(self) -> dict[str, Hello]:
        """Waits until every agent said Hello; fails fast when a process exits first.

        The deadline is ``connect_timeout`` after the last Hello, not after the start: on a
        loaded machine the processes' imports take turns on the cores, and the agents keep
        connecting one by one however long all of them take; one that never does still
        fails the start within ``connect_timeout`` of the last progress.
        """
        deadline = time.monotonic() + self.connect_timeout
        pending = len(self._hellos)
        while True:
            waiting = [a for a, f in self._hellos.items() if not f.done()]
            if not waiting:
                return {a: f.result() for a, f in self._hellos.items()}
            if len(waiting) < pending:
                pending, deadline = len(waiting), time.monotonic() + self.connect_timeout
            for agent in waiting if self.processes is not None else ():
                status = self.processes.exited(agent)
                if status is not None:
                    raise TcpStartupError(
                        f"{agent}'s process exited with status {status} before connecting (its stderr says why)")
            if time.monotonic() >= deadline:
                raise TcpStartupError(f"agent(s) {waiting} did not connect to the environment within "
                                      f"{self.connect_timeout:g} s of the last one that did")
            await asyncio.wait([self._hellos[a] for a in waiting], timeout=0.05)

    async def _await_ready(self) -> None:
        """Waits for every agent's Ready, each within ``connect_timeout`` of the one before (as
        the Hellos); a Failure or a lost link fails the start."""
        problems = []
        try:
            for agent, link in self._links.items():
                async with asyncio.timeout(self.connect_timeout):
                    reply = await link.replies.get()
                if isinstance(reply, Failure):
                    problems.append(f"{agent}: {reply.error}")
                elif isinstance(reply, AgentLost):
                    problems.append(f"{agent}: its link ended ({reply.reason})")
                elif not isinstance(reply, Ready):
                    problems.append(f"{agent}: expected Ready, got {type(reply).__name__}")
        except TimeoutError:
            raise TcpStartupError(
                f"the agents did not link to their neighbours within {self.connect_timeout:g} s of the last Ready; "
                f"{'; '.join(problems) or 'none reported a problem'}"
            ) from None
        if problems:
            raise TcpStartupError("agents could not link to their neighbours: " + "; ".join(problems))

    # ----- the episode ------------------------------------------------------------------

    async def begin_interval(self, interval: int) -> list[AgentLost]:
        """Injects this interval's faults: SIGKILLs the agents they hit; returns them."""
        killed = []
        for fault in self.faults:
            if fault.interval == interval and fault.kind == "kill":
                await self.processes.kill(fault.agent)
                killed.append(AgentLost(fault.agent, "killed by an injected fault", "kill"))
        return killed

    def fail(self, failure: Failure) -> None:
        """Nothing to do: the agents' neighbour links end when the failed process exits."""

    def take_events(self) -> list[dict[str, Any]]:
        events, self._events = self._events, []
        return events

    def _on_report(self, agent: str, envelope: ReportEnvelope) -> None:
        """Called by a link's reader: only records (the runner tells the observers from its own task)."""
        self._traffic.extend(envelope.sent)
        for neighbour, reason in envelope.dropped.items():
            self.log(f"environment: {agent} dropped its link to {neighbour} in interval {envelope.interval}: {reason}")
            self._events.append({"agent": agent, "interval": envelope.interval, "kind": "neighbour_lost",
                                 "neighbour": neighbour})

    # ----- the end ----------------------------------------------------------------------

    def traffic(self) -> tuple[Message, ...]:
        return traffic_order(self._traffic, self._topology, self.messages) if self.record else ()

    async def stop(self, live: Sequence[str]) -> None:
        for agent in live:
            self._links[agent].commands.put_nowait(Stop())
        await self._shutdown(self.stop_timeout)

    async def _shutdown(self, grace: float) -> None:
        if self.processes is not None:
            await self.processes.shutdown(grace)
        for link in self._links.values():
            link.close()

    def close(self) -> None:
        """SIGKILLs any agent process still running (the last resort, after the event loop ended)."""
        if self.processes is not None:
            self.processes.kill_all()


def run_controller_tcp(
    controller: str, physics: CreatureConfig, seed: int = 0, options: Mapping[str, Any] | None = None, *,
    record_messages: bool = False, observers: Sequence[EpisodeObserver] = (), reply_timeout: float = 30.0,
    faults: Sequence[Fault] = (), **pool_options: Any,
) -> EpisodeResult:
    """Runs one episode of ``controller`` with one process per unit (``selfex run --transport tcp``),
    for ``physics.max_intervals`` intervals.

    Gives the result of :func:`~selfex_marl.runtime.runner.run_episode` for the same
    controller, options and seed, bit for bit, when no fault happens.

    Args:
        controller: the controller's name (the agent processes resolve it too).
        physics: the creature.
        seed: the run's seed.
        options: the controller's options, JSON-ready once its ``prepare`` has run.
        pool_options: further :class:`ProcessPool` arguments (timeouts, ``max_frame``, ``log``).

    Raises:
        TcpStartupError: the agents could not be started, connected or linked in time.
        ValueError: an unknown controller, a options that is not JSON-ready, a fault that
            does not fit the run.
    """
    options = resolve_controller(controller).prepare(physics, options)  # once, here: e.g. SelfEx's pre-experiment
    env = CreatureEnv(physics)
    try:
        pool = ProcessPool(controller, options, record=record_messages,
                           faults=check_faults(faults, env.possible_agents, physics.max_intervals), **pool_options)
        return EpisodeRunner(env, pool, reply_timeout, observers, log=pool.log).run(controller, seed)
    finally:
        env.close()
