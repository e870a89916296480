"""A creature across hosts: the environment and each unit in a network namespace of its own,
every connection over TLS and through a fault proxy (``fault_proxy.py``) in the hub.

Each unit's connections pass three proxies of their own: its link to the environment,
its listener (dialled by its lower neighbour) and its higher neighbour's listener (which
it dials), so one unit can be partitioned alone. Skipped, saying why, where network
namespaces cannot be made (they can as root on this project's machines and CI).
"""

from __future__ import annotations

import json
import socket
import ssl
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.distributed.fault_proxy import FaultProxy
from tests.distributed.hosts import HUB_ADDRESS, Hosts, netns_unavailable
from tests.distributed.runs import inprocess_json
from tests.golden_compare import without_provenance

from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.auth import create_secret_file
from selfex_marl.runtime.pre_experiment import PreExperimentConfig, run_pre_experiment

WHY_NOT = netns_unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces: {WHY_NOT}")
PORT = 7000  # every host listens here; the proxies in the hub at 7000 + 100 * kind + unit
ENV_PROXY, LISTENER_PROXY = 7200, 7100


class Creature:
    """An environment and ``n`` units on their hosts, behind their proxies; the run's files in ``folder``."""

    def __init__(self, folder: Path, n: int, cache: Path, **proxy_faults: float) -> None:
        self.folder, self.n, self.cache = folder, n, cache
        self.units = [f"unit_{k}" for k in range(n)]
        self.hosts = Hosts(["env", *self.units])
        self.secret = folder / "run.secret"
        create_secret_file(self.secret)
        env = (self.hosts.addresses["env"], PORT)
        self.env_proxies = [self._proxy(ENV_PROXY + k, env, k, proxy_faults) for k in range(n)]
        self.listener_proxies = [self._proxy(LISTENER_PROXY + k, (self.hosts.addresses[u], PORT), k, proxy_faults)
                                 for k, u in enumerate(self.units)]
        self.env: subprocess.Popen | None = None
        self.unit_processes: dict[str, subprocess.Popen] = {}
        self.env_lines: list[str] = []

    def _proxy(self, port: int, target: tuple[str, int], seed: int, faults: dict) -> FaultProxy:
        return FaultProxy((HUB_ADDRESS, port), target, seed=seed, in_thread=self.hosts.enter_hub, **faults).start()

    def start_env(self, intervals: int, *options: str) -> None:
        argv = [sys.executable, "-m", "selfex_marl.cli", "--physics", f"n_units={self.n}", "run", "--transport",
                "tcp", "--listen", f"{self.hosts.addresses['env']}:{PORT}", "--secret-file", str(self.secret),
                "--repertoires", str(self.cache), "--intervals", str(intervals), "--json",
                str(self.folder / "tcp.json"), "--wait", "120", *options]
        self.env = subprocess.Popen(self.hosts.command("env", argv), stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
        threading.Thread(target=lambda: self.env_lines.extend(self.env.stdout), daemon=True).start()

    def start_unit(self, k: int, *options: str, name: str | None = None, secret: Path | None = None) -> subprocess.Popen:
        unit = self.units[k]
        argv = [sys.executable, "-m", "selfex_marl.cli", "unit", "--join", f"{HUB_ADDRESS}:{ENV_PROXY + k}",
                "--unit", name or unit, "--secret-file", str(secret or self.secret), "--repertoires", str(self.cache),
                "--listen", f"{self.hosts.addresses[unit]}:{PORT}", "--advertise",
                f"{HUB_ADDRESS}:{LISTENER_PROXY + k}", *options]
        process = subprocess.Popen(self.hosts.command(unit, argv), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                   text=True)
        if name is None:
            self.unit_processes[unit] = process
        return process

    def wait_for_line(self, text: str, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while not any(text in line for line in self.env_lines):
            assert time.monotonic() < deadline, f"the environment never said {text!r}: {self.env_lines[-5:]}"
            assert self.env.poll() is None, f"the environment exited: {self.env_lines[-5:]}"
            time.sleep(0.05)

    def result(self) -> dict:
        return json.loads((self.folder / "tcp.json").read_text())

    def partition(self, k: int) -> None:
        """Cuts unit ``k`` off: its link to the environment and both neighbour links."""
        for proxy in self._proxies_of(k):
            proxy.partition()

    def heal(self, k: int) -> None:
        for proxy in self._proxies_of(k):
            proxy.heal()

    def _proxies_of(self, k: int) -> list[FaultProxy]:
        return [self.env_proxies[k], *self.listener_proxies[k:k + 2]]

    def close(self) -> None:
        for process in [self.env, *self.unit_processes.values()]:
            if process is not None and process.poll() is None:
                process.kill()
                process.wait(10)
        for proxy in self.env_proxies + self.listener_proxies:
            proxy.close()
        self.hosts.close()


@pytest.fixture(scope="module")
def pre10(tmp_path_factory):
    """A short pre-experiment of a 10-unit creature."""
    return run_pre_experiment(CreatureConfig(n_units=10), settings=PreExperimentConfig(intervals_per_pattern=10),
                              cache_dir=tmp_path_factory.mktemp("cache10"))


@pytest.fixture
def creature(tmp_path):
    made = []
    yield lambda n, cache, **faults: made.append(Creature(tmp_path, n, cache, **faults)) or made[-1]
    for one in made:
        one.close()


def test_ten_hosts_over_tls_through_20ms_of_jittered_latency_give_the_inprocess_run(tmp_path, pre10, creature):
    run = creature(10, pre10.cache_path, latency=0.02, jitter=0.005, bandwidth=2e6)
    run.start_env(10)
    for k in range(10):
        run.start_unit(k)
    assert run.env.wait(300) == 0, run.env_lines[-10:]
    assert [p.wait(30) for p in run.unit_processes.values()] == [0] * 10
    assert "(TLS)" in run.env_lines[0]
    assert without_provenance(run.result()) == without_provenance(inprocess_json(tmp_path, 10, pre10.cache_path, 10))


def test_a_partitioned_unit_is_dropped_as_a_killed_one_and_stays_out_when_it_heals(tmp_path, pre, creature):
    """unit_2 cut off for longer than the neighbours' timeout (5 s) and the run's --unit-timeout (7 s)."""
    run = creature(4, pre.cache_path)
    run.start_env(8, "--unit-timeout", "7")
    for k in range(4):
        run.start_unit(k, "--timeout", "20")
    run.wait_for_line("interval    1")
    run.partition(2)
    run.wait_for_line("unit_2 is passive", timeout=60)
    run.heal(2)
    assert run.env.wait(120) == 0, run.env_lines[-10:]
    faults = run.result()["faults"]
    lost = [f for f in faults if f["kind"] == "lost"]
    # lost after the cut and before the end: how many intervals pass between "interval 1" and the cut
    # taking hold is the machine's speed (2-3 on a loaded machine, 4 on an idle one)
    assert [f["agent"] for f in lost] == ["unit_2"] and 2 <= lost[0]["interval"] < 8
    assert {(f["agent"], f["neighbour"]) for f in faults if f["kind"] == "neighbour_lost"} == {
        ("unit_1", "unit_2"), ("unit_3", "unit_2")}
    assert run.result()["intervals"] == 8  # every interval measured
    unit_2 = run.unit_processes["unit_2"]
    assert unit_2.wait(30) == 1  # healed, it finds its links closed: it stays out and exits
    assert [run.unit_processes[u].wait(30) for u in ("unit_0", "unit_1", "unit_3")] == [0, 0, 0]


def test_when_the_environments_host_vanishes_every_unit_exits_within_its_timeout(tmp_path, pre, creature):
    run = creature(4, pre.cache_path)
    run.start_env(50)
    for k in range(4):
        run.start_unit(k, "--timeout", "3")
    run.wait_for_line("interval    1")
    for proxy in run.env_proxies:  # the host is gone without a word: no FIN, no RST ever arrives
        proxy.half_open()
    run.env.kill()
    start = time.monotonic()
    statuses = [p.wait(30) for p in run.unit_processes.values()]
    assert statuses == [1] * 4 and time.monotonic() - start < 3 + 5  # their timeout, and the machine's lag
    assert all("gave up the environment link: no frame within 3 s" in p.stderr.read()
               for p in run.unit_processes.values())


def attack(hosts: Hosts, attempts) -> Callable[[], object]:
    """Runs ``attempts()`` in a thread on the hub (where the proxies are); returns what waits for its result."""
    out: list = []

    def in_hub() -> None:
        hosts.enter_hub()
        try:
            out.append(attempts())
        except Exception as exc:  # noqa: BLE001 - raised again in the test's thread
            out.append(exc)

    def result() -> object:
        thread.join(90)
        if isinstance(out[0], Exception):
            raise out[0]
        return out[0]

    thread = threading.Thread(target=in_hub)
    thread.start()
    return result


def challenged(sock) -> str:
    """Reads a listener's Challenge off ``sock``; returns its nonce."""
    from selfex_marl.distributed.wire import decode_challenge

    head = sock.recv(4)
    (length,) = struct.unpack(">I", head)
    body = b""
    while len(body) < length:
        body += sock.recv(length - len(body))
    return decode_challenge(body).nonce


def test_strangers_are_refused_and_the_run_goes_on_with_the_honest_units(tmp_path, pre, creature):
    """A plaintext client, a replayed Hello, a non-neighbour peer, a wrong secret, a name taken twice."""
    from selfex_marl.distributed.auth import hello_proof, peer_proof, read_secret_file
    from selfex_marl.distributed.tls import binding as cert_binding
    from selfex_marl.distributed.wire import Hello, PeerHello, encode

    run = creature(4, pre.cache_path)
    secret = read_secret_file(run.secret)
    run.start_env(3)
    for k in (0, 2, 3):  # unit_1 later: till then unit_2's listener waits for it
        run.start_unit(k)
    run.wait_for_line("unit_2 joined")

    def attempts() -> list[bytes]:
        tls = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        tls.check_hostname, tls.verify_mode = False, ssl.CERT_NONE
        ends = []
        with socket.create_connection((HUB_ADDRESS, ENV_PROXY + 1), timeout=10) as plain:  # plaintext at TLS
            plain.sendall(encode(Hello("unit_1", 1, "selfex", "h", 1, "0" * 64)))
            try:
                ends.append(plain.recv(64))
            except ConnectionResetError:
                ends.append(b"")
        with tls.wrap_socket(socket.create_connection((HUB_ADDRESS, ENV_PROXY + 1), timeout=10)) as sock:
            nonce = challenged(sock)  # seen, and a Hello proved for it, never sent on this connection
            binding = cert_binding(sock.getpeercert(binary_form=True))
            replayed = encode(Hello("unit_1", 1, "selfex", "h", 1,
                                    hello_proof(secret, nonce, binding, "unit_1", 1, "h", 1)))
        with tls.wrap_socket(socket.create_connection((HUB_ADDRESS, ENV_PROXY + 1), timeout=10)) as sock:
            challenged(sock)  # a new nonce: the replayed proof is for another
            sock.sendall(replayed)
            ends.append(sock.recv(64))
        return ends

    def peer_attempt() -> bytes:  # unit_2's neighbour listener: unit_3 is no lower neighbour of it
        tls = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        tls.check_hostname, tls.verify_mode = False, ssl.CERT_NONE
        with tls.wrap_socket(socket.create_connection((HUB_ADDRESS, LISTENER_PROXY + 2), timeout=60)) as sock:
            nonce = challenged(sock)
            binding = cert_binding(sock.getpeercert(binary_form=True))
            sock.sendall(encode(PeerHello("unit_3", peer_proof(secret, nonce, binding, "unit_3", "unit_2"))))
            return sock.recv(64)  # refused once unit_2 knows its neighbours (its Setup)

    assert attack(run.hosts, attempts)() == [b""] * 2  # each closed without a word
    peer = attack(run.hosts, peer_attempt)
    wrong = tmp_path / "wrong.secret"
    create_secret_file(wrong)
    assert run.start_unit(1, "--timeout", "5", secret=wrong).wait(60) == 1
    assert run.start_unit(1, "--timeout", "5", name="unit_0").wait(60) == 1  # unit_0 joined already
    run.start_unit(1)
    assert run.env.wait(120) == 0, run.env_lines[-10:]
    assert [p.wait(30) for p in run.unit_processes.values()] == [0] * 4
    assert peer() == b""
    assert without_provenance(run.result()) == without_provenance(inprocess_json(tmp_path, 4, pre.cache_path, 3))
    said = "".join(run.env_lines)
    assert said.count("a Hello as 'unit_1' without proof of this run's secret") == 1  # the replay
    assert "'unit_0' is not an agent of this run, or is connected already" in said
    unit_2 = run.unit_processes["unit_2"].stderr.read()
    assert "'unit_3' is not an expected neighbour of unit_2" in unit_2
