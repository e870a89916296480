"""Whole runs with one process per lymphnode: faults, startup failures, cleanup.

That a tcp run equals the in-process run bit for bit is the kit's tcp check
(tests/testing/test_kit.py) and the golden files (tests/test_golden.py).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import asdict

import numpy as np
import psutil
import pytest

from tests.golden_compare import without_provenance

from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.process_pool import (
    ProcessPool,
    TcpStartupError,
    agent_command,
    run_controller_tcp,
)
from selfex_marl.distributed.faults import Fault
from selfex_marl.distributed.wire import Hello, decode_challenge, encode
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime import EpisodeObserver, EpisodeRunner, run_episode

N_UNITS = 4
PHYSICS = CreatureConfig(n_units=N_UNITS, max_intervals=5)  # the physics of conftest's pre fixture
INTERVALS = PHYSICS.max_intervals


class ForceLog(EpisodeObserver):
    """Keeps every applied force, and every fault event."""

    def __init__(self) -> None:
        self.forces: list[dict[str, np.ndarray]] = []
        self.faults: list[dict] = []

    def on_step(self, env, infos) -> None:
        self.forces.append({a: info["applied_force"] for a, info in infos.items()})

    def on_fault(self, event) -> None:
        self.faults.append(event)


@pytest.fixture(scope="module")
def inprocess(pre):
    return run_episode("selfex", PHYSICS, 3, options={"repertoires": pre.repertoires}, record_messages=True)


def test_a_killed_unit_turns_passive_its_neighbours_carry_on_and_the_run_ends(pre, inprocess):
    log = ForceLog()
    start = time.monotonic()
    result = run_controller_tcp("selfex", PHYSICS, 3, {"repertoires": str(pre.cache_path)}, record_messages=True, observers=[log],
                             faults=[Fault("kill", "unit_2", 2)])
    assert time.monotonic() - start < 20
    assert result.failure is None and result.metrics.intervals == INTERVALS  # all intervals ran
    expected = [{"agent": "unit_2", "interval": 2, "kind": "kill"},
                {"agent": "unit_1", "interval": 2, "kind": "neighbour_lost", "neighbour": "unit_2"},
                {"agent": "unit_3", "interval": 2, "kind": "neighbour_lost", "neighbour": "unit_2"}]
    assert result.to_json()["faults"] == expected
    assert sorted(log.faults, key=str) == sorted(expected, key=str)  # the observer hook saw them too
    # passive: zero force from interval 2 on (steps 4, 5, ...)
    assert all(not step["unit_2"].any() for step in log.forces[4:])
    # before the kill, exactly the fault-free run
    early = [m.to_bytes() for m in result.traffic if m.interval < 2]
    assert early == [m.to_bytes() for m in inprocess.traffic if m.interval < 2]
    # from the kill on, nobody talks to unit_2, and the others go on talking every interval
    late = [m for m in result.traffic if m.interval >= 2]
    assert not [m for m in late if "unit_2" in (m.sender, m.receiver)]
    pairs = {(m.interval, m.sender, m.receiver) for m in late}
    for interval in range(2, INTERVALS):
        assert {(interval, "unit_0", "unit_1"), (interval, "unit_1", "unit_0"),
                (interval, "unit_3", "unit_2")} - pairs == {(interval, "unit_3", "unit_2")}
    for row in result.reports[2:]:
        assert set(row) == {"unit_0", "unit_1", "unit_3"}  # the neighbours adapted every interval


def test_strangers_at_the_environments_port_are_refused_and_the_run_is_unchanged(pre, inprocess):
    """Malformed, unknown-type, impersonating and oversized frames at a live environment."""
    replies = []

    def attack(port: int) -> None:
        def send(data: bytes) -> None:
            with socket.create_connection(("127.0.0.1", port), timeout=2) as sock:
                sock.sendall(data)
                sock.settimeout(2)
                replies.append(read_all(sock))  # the Challenge, then b"" once the environment closed it

        for payload in [b"\x0e{bad}", b'\x0e{"agent": 7, "pid": 1, "controller": "selfex", "host": "", "port": 9, '
                        b'"proof": ""}', b"\x03", b"\xff"]:
            send(struct.pack(">I", len(payload)) + payload)
        send(encode(Hello("unit_0", 1, "selfex", "127.0.0.1", 9)))  # a well-formed Hello, from the wrong process
        send(struct.pack(">I", 1 << 31))  # oversized
        while pool.processes is None:
            time.sleep(0.01)
        # the issue's attack: unit_3's real pid (as /proc shows it), but no proof of the run's secret
        send(encode(Hello("unit_3", pool.processes.procs["unit_3"].pid, "selfex", "127.0.0.1", 9, proof="0" * 64)))

    errors = []
    env = CreatureEnv(PHYSICS)
    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, record=True, log=errors.append,
                       on_listening=lambda port: threading.Thread(target=attack, args=(port,)).start())
    result = EpisodeRunner(env, pool).run("selfex", 3)
    env.close()
    assert json.dumps(result.to_json()) == json.dumps(inprocess.to_json())
    assert [m.to_bytes() for m in result.traffic] == [m.to_bytes() for m in inprocess.traffic]
    refused = [e for e in pool.errors if "refused a connection" in e]
    assert len(refused) == 7 and len(replies) == 7
    assert all(decode_challenge(reply[4:]) and len(reply) == 4 + struct.unpack(">I", reply[:4])[0]
               for reply in replies)  # a challenge each, a new one each time, and nothing else
    assert len({reply for reply in replies}) == 7
    for text in ["malformed agent->env Hello frame", "Hello.agent must be str",
                 "a Hello as 'unit_0' without proof of this run's secret",
                 "unknown agent->env frame kind 3 (Stop)", "kind 255 (not a kind of this protocol)",
                 "more than max_size"]:
        assert any(text in e for e in refused), text


def read_all(sock: socket.socket) -> bytes:
    """What a socket receives until the other end closes it (or resets it: what it sent was not read)."""
    data = b""
    try:
        while chunk := sock.recv(4096):
            data += chunk
    except ConnectionResetError:
        pass
    return data


def sleeper(agent, unit, port):
    return [sys.executable, "-c", "import time; time.sleep(600)"]  # killed when the start fails


def test_a_peer_that_never_connects_fails_the_start_in_bounded_time(pre, startup_window):
    env = CreatureEnv(PHYSICS)

    def command_for(agent, unit, port):
        if agent == "unit_1":
            return sleeper(agent, unit, port)
        return agent_command(agent, env_port=port, controller="selfex", connect_timeout=startup_window,
                             idle_timeout=10.0, max_frame=1 << 20)

    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, connect_timeout=startup_window,
                       command_for=command_for)
    start = time.monotonic()
    with pytest.raises(TcpStartupError, match=(r"agent\(s\) \['unit_1'\] did not connect to the environment "
                                               rf"within {re.escape(f'{startup_window:g}')} s")):
        EpisodeRunner(env, pool).run("selfex", 0)
    assert time.monotonic() - start < startup_window + 6.5  # the window, then the processes killed at once
    assert pool.processes.alive() == []  # the sleeper was killed too
    env.close()


def test_agents_that_connect_one_by_one_slower_than_the_timeout_in_all_still_start(pre, inprocess, startup_window):
    """A loaded machine: the agents' starts take turns, all of them longer than ``connect_timeout``.

    The timeout is measured (``startup_window``: what this machine takes now to start
    agents); each agent starts 0.6 of it after the one before, so the last connects after
    1.8 windows and more, each within a window of the one before: the deadline runs
    from the last progress, and the run is the in-process one.
    """
    env = CreatureEnv(PHYSICS)
    stagger = 0.6 * startup_window

    def command_for(agent, unit, port):
        command = agent_command(agent, env_port=port, controller="selfex", connect_timeout=startup_window,
                                idle_timeout=300.0, max_frame=1 << 20)  # the pool's: the first waits for Setup
        return ["sh", "-c", f'sleep {unit * stagger:.3f}; exec "$@"', "sh", *command]  # exec: the pid stays

    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, connect_timeout=startup_window,
                       command_for=command_for)
    start = time.monotonic()
    result = EpisodeRunner(env, pool).run("selfex", 3)
    env.close()
    assert time.monotonic() - start > 3 * stagger > startup_window
    assert result.failure is None and result.to_json() == inprocess.to_json()


def test_an_agent_that_exits_before_connecting_is_named(pre, startup_window):
    env = CreatureEnv(PHYSICS)

    def command_for(agent, unit, port):  # this process cannot start: it exits with status 2
        return [*agent_command(agent, env_port=port, controller="selfex", connect_timeout=20, idle_timeout=10.0,
                               max_frame=1 << 20), "--no-such-option"]

    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, connect_timeout=20, command_for=command_for)
    start = time.monotonic()
    with pytest.raises(TcpStartupError, match=r"process exited with status 2 before connecting"):
        EpisodeRunner(env, pool).run("selfex", 0)
    assert time.monotonic() - start < startup_window + 8.5  # at once, not after connect_timeout (20 s)
    env.close()


def test_a_controller_that_cannot_be_built_fails_before_any_process_starts():
    env = CreatureEnv(PHYSICS)
    pool = ProcessPool("selfex", {"repertoires": "/nonexistent/pre_experiment.npz"})
    with pytest.raises(ValueError, match="factory of controller 'selfex' failed: FileNotFoundError"):
        EpisodeRunner(env, pool).run("selfex", 0)
    assert pool.processes is None
    env.close()
    with pytest.raises(ValueError, match="JSON-ready"):
        ProcessPool("selfex", {"repertoires": object()})


class Explodes(EpisodeObserver):
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def on_interval(self, interval, reports, metrics) -> None:
        if interval == 1:
            raise self.exc


@pytest.mark.parametrize("exc", [RuntimeError("observer bug"), KeyboardInterrupt()])
def test_processes_are_cleaned_up_when_the_run_raises(pre, exc):
    pids = []
    env = CreatureEnv(PHYSICS)
    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, on_listening=lambda port: pids.append(os.getpid()))
    with pytest.raises(type(exc)):
        EpisodeRunner(env, pool, observers=[Explodes(exc)]).run("selfex", 0)
    env.close()
    assert len(pool.processes.procs) == N_UNITS and pool.processes.alive() == []


def cli(*args, cache):
    return [sys.executable, "-m", "selfex_marl.cli", "--physics", "n_units=3", "run",
            "--intervals", "3", "--cache-dir", str(cache), *args]


def test_cli_tcp_equals_in_process_refuses_bad_faults_and_ctrl_c_leaves_no_orphans(tmp_path, capsys):
    from selfex_marl.cli import main as cli_main

    cache = tmp_path / "cache"
    outputs = {}
    for transport in ("inprocess", "tcp"):
        json_path, messages = tmp_path / f"{transport}.json", tmp_path / f"{transport}.jsonl"
        done = subprocess.run(cli("--transport", transport, "--json", str(json_path), "--messages", str(messages),
                                  cache=cache), capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        outputs[transport] = (without_provenance(json.loads(json_path.read_text())), messages.read_bytes())
    assert outputs["tcp"] == outputs["inprocess"]  # every bit: json's floats round-trip exactly

    for args, error in [(["--inject-fault", "kill:unit_1@1"], "--inject-fault needs --transport tcp"),
                        (["--transport", "tcp", "--inject-fault", "kill:unit_7@1"], "no agent 'unit_7'"),
                        (["--transport", "tcp", "--inject-fault", "kill:unit_1@3"], "interval must be in 0..2"),
                        (["--transport", "tcp", "--controller", "nope"], "unknown controller 'nope'")]:
        assert cli_main(cli(*args, cache=cache)[3:]) == 2
        assert error in capsys.readouterr().err

    run = subprocess.Popen(cli("--transport", "tcp", "--intervals", "500", cache=cache), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # a background shell may ignore SIGINT
    try:
        line = ""
        while "interval    1" not in line:
            line = run.stdout.readline()
            assert line, run.stderr.read()
        agents = psutil.Process(run.pid).children()
        assert len(agents) == 3
        run.send_signal(signal.SIGINT)
        assert run.wait(timeout=20) == 130
        assert "interrupted" in run.stderr.read()
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        run.stdout.close()
        run.stderr.close()
    psutil.wait_procs(agents, timeout=5)
    assert not [p for p in agents if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


def test_a_fault_is_in_the_rerun_log(pre, tmp_path):
    from rerun.chunk import RrdReader

    from selfex_marl.telemetry import RunRecorder, entities

    path = tmp_path / "fault.rrd"
    with RunRecorder(path, PHYSICS, controller="selfex", seed=3) as recorder:
        result = run_controller_tcp("selfex", PHYSICS, 3, {"repertoires": str(pre.cache_path)}, record_messages=True, observers=[recorder],
                                 faults=[Fault("kill", "unit_1", 1)])
    assert result.metrics.intervals == INTERVALS
    texts = [text for chunk in RrdReader(path).stream() if chunk.entity_path == entities.FAULTS
             for text in chunk.to_record_batch().column("TextLog:text").to_pylist()]
    flat = [t[0] if isinstance(t, list) else t for t in texts]
    assert len(flat) == len(result.faults) == 3  # the kill and both neighbours' lost links
    assert any("agent unit_1" in t and "kind kill" in t for t in flat)


def test_tcp_reads_the_same_expected_seeding_as_in_process(pre):
    from selfex_marl.agents import SelfExConfig
    from selfex_marl.runtime.pre_experiment import PreExperimentConfig, run_pre_experiment

    config = SelfExConfig(expected_seeding="unperturbed", expected_update="running_mean")
    seeded = run_pre_experiment(PHYSICS, config, settings=PreExperimentConfig(intervals_per_pattern=10),
                                cache_dir=pre.cache_path.parent)
    physics = CreatureConfig(n_units=N_UNITS, max_intervals=3)
    local = run_episode("selfex", physics, 1, options={"selfex": config, "repertoires": seeded.repertoires})
    tcp = run_controller_tcp("selfex", physics, 1, {"selfex": asdict(config), "repertoires": str(pre.cache_path)})
    assert json.dumps(tcp.to_json()) == json.dumps(local.to_json())


def test_spawned_units_over_tls_give_the_inprocess_run_and_refuse_a_plaintext_client(pre, inprocess):
    """``ProcessPool(tls=True)``: the spawned processes encrypt every link (what TLS alone costs,
    bench_tcp.py), and a client that speaks plaintext to the environment gets no frame back,
    only the TLS layer's refusal."""
    replies = []

    def plaintext_client(port: int) -> None:
        with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
            sock.sendall(encode(Hello("unit_0", 1, "selfex", "127.0.0.1", 9)))
            sock.settimeout(5)
            replies.append(read_all(sock))

    clients = []

    def start_client(port: int) -> None:
        clients.append(threading.Thread(target=plaintext_client, args=(port,)))
        clients[-1].start()

    env = CreatureEnv(PHYSICS)
    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, record=True, tls=True,
                       on_listening=start_client)
    result = EpisodeRunner(env, pool).run("selfex", 3)
    env.close()
    for client in clients:
        client.join(10)
    assert json.dumps(result.to_json()) == json.dumps(inprocess.to_json())
    assert [m.to_bytes() for m in result.traffic] == [m.to_bytes() for m in inprocess.traffic]
    assert len(replies) == 1 and (not replies[0] or replies[0][0] == 0x15)  # nothing, or a TLS alert record
