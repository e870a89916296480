"""A creature across hosts: the environment and each unit in a network namespace of its own,
every connection over TLS and through a fault proxy (``fault_proxy.py``) in the hub.

Each unit's connections pass three proxies of their own: its link to the environment,
its listener (dialled by its lower neighbour) and its higher neighbour's listener (which
it dials), so one unit can be partitioned alone. Skipped, saying why, where network
namespaces cannot be made (they can as root on this project's machines and CI).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.distributed.fault_proxy import FaultProxy
from tests.distributed.hosts import HUB_ADDRESS, Hosts, netns_unavailable
from tests.golden_compare import without_provenance

from selfex_marl.cli.main import main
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


def inprocess_json(folder: Path, n: int, cache: Path, intervals: int) -> dict:
    out = folder / "inprocess.json"
    assert main(["--physics", f"n_units={n}", "run", "--repertoires", str(cache), "--intervals", str(intervals),
                 "--json", str(out)]) == 0
    return json.loads(out.read_text())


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
    assert [f["agent"] for f in lost] == ["unit_2"] and 2 <= lost[0]["interval"] <= 3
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
