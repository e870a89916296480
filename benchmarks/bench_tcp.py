"""Transport overhead: one process per lymphnode over TCP against one asyncio task per agent.

The same SelfEx episode (same seed, so the same physics, the same messages and the same
lymphnode work: the runs are bit-identical) runs in-process and over ``--transport tcp``.
Only the time *outside* ``env.step`` is counted, from ``reset`` to the last interval's
end (agents, messages, the runner), so the comparison isolates the transport whatever
the physics costs; process start and stop are timed apart. The physics is made light
anyway (``timestep`` 0.01 s: 100 steps per phase instead of 200) only so that the runs
take less time; the agents' side does not depend on it.

Two figures per size, medians over interleaved pairs:

* wall: milliseconds per interval outside the steps (what a run waits for);
* CPU: milliseconds of CPU per interval outside the steps, over the environment process
  and, for tcp, every agent process (what the transport costs, whatever the machine's
  load and core count; on a machine with fewer cores than agents the wall figure is at
  least this over the core count).

The machine's load average is printed: other work on it inflates the wall figures of the
tcp runs most (11+ processes must be scheduled per phase).

Then, at 10 units, a spawned tcp run over TLS (``ProcessPool(tls=True)``: the same processes,
every connection encrypted; TLS alone, the target's figure) and the runs whose units join
(``selfex unit --join``, every connection TLS), interleaved round by round with an
in-process run and a spawned plaintext tcp run of the same seed, each checked equal to the
in-process result: the joined runs over 127.0.0.1; across
network namespaces (the environment in the hub of ``tests/distributed/hosts.py``, each
unit in its own, over veth pairs and a bridge); and there with every connection through a
``tests/distributed/fault_proxy.py`` adding 20 ms each way (the proxies run in this
process, so that row's CPU figure includes them). A run that joins is always TLS, so a
plaintext run across namespaces does not exist: the loopback rows split the TLS cost from
the namespaces'. The namespace rows need root (``CAP_SYS_ADMIN``, ``CAP_NET_ADMIN``) and
are skipped, saying why, without it.

Targets: tcp adds <= 5 ms wall per interval at 10 units; TLS adds <= 20 % to the spawned
tcp run's overhead (the spawned TLS run against the spawned plaintext one). The last line is
the TLS figure (or, with ``--no-tls``, the 10-unit tcp one).

    .venv/bin/python benchmarks/bench_tcp.py [--units 10 20 50] [--intervals 30] [--pairs 3] [--no-tls]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import psutil

from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.auth import create_secret_file, read_secret_file
from selfex_marl.distributed.process_pool import Listen, ProcessPool
from selfex_marl.distributed.tls import tls_config
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.pre_experiment import (
    PreExperimentConfig,
    run_pre_experiment,
)
from selfex_marl.runtime import EpisodeObserver, EpisodeRunner, run_episode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test hosts and proxy live under tests/
from tests.distributed.fault_proxy import FaultProxy  # noqa: E402
from tests.distributed.hosts import HUB_ADDRESS, Hosts, netns_unavailable  # noqa: E402

CLI = [sys.executable, "-m", "selfex_marl.cli"]
PORT = 7000  # with the proxies: every host listens here, the proxies in the hub at 7000 + 100 * kind + unit
ENV_PROXY, LISTENER_PROXY = 7200, 7100


class _OutsideStepClock(EpisodeObserver):
    """Wall and CPU time between steps (everything but the physics), up to the last interval's end.

    Args:
        processes: returns the agent processes whose CPU time counts too (tcp), or None.
    """

    def __init__(self, processes=None) -> None:
        self.wall = self.cpu = 0.0
        self.intervals = 0
        self.reset_at = self.end_at = 0.0
        self._processes = processes
        self._agents: list[psutil.Process] = []
        self._agents_cpu = 0.0
        self._mark = self._cpu_mark = 0.0

    def _agent_cpu(self) -> float:
        return sum(sum(p.cpu_times()[:2]) for p in self._agents)

    def on_reset(self, env) -> None:
        if self._processes is not None:
            self._agents = [psutil.Process(pid) for pid in self._processes()]
            self._agents_cpu = self._agent_cpu()
        self._mark = self.reset_at = time.perf_counter()
        self._cpu_mark = time.process_time()
        original = env.step

        def timed_step(actions):
            self.wall += time.perf_counter() - self._mark
            self.cpu += time.process_time() - self._cpu_mark
            out = original(actions)
            self._mark, self._cpu_mark = time.perf_counter(), time.process_time()
            return out

        env.step = timed_step

    def on_interval(self, interval, reports, metrics) -> None:
        now = time.perf_counter()
        self.wall += now - self._mark
        self.cpu += time.process_time() - self._cpu_mark
        self._mark, self._cpu_mark, self.end_at = now, time.process_time(), now
        self.intervals += 1
        if interval + 1 == metrics.intervals and self._agents:  # agents idle during steps: all theirs counts
            self.agents_cpu_total = self._agent_cpu() - self._agents_cpu

    def per_interval(self) -> tuple[float, float]:
        """(wall, CPU) seconds per interval."""
        cpu = self.cpu + getattr(self, "agents_cpu_total", 0.0)
        return self.wall / self.intervals, cpu / self.intervals


def physics(n_units: int, intervals: int) -> CreatureConfig:
    """A light physics for ``n_units`` (arena grown to fit the chain)."""
    arena = max(40.0, n_units * 1.2 + 10.0)
    return CreatureConfig(n_units=n_units, timestep=0.01, arena_size=arena, max_intervals=intervals)


def timed_pair(config: CreatureConfig, pre, seed: int) -> dict[str, float]:
    """Times one in-process and one tcp run of the same episode."""
    inproc = _OutsideStepClock()
    run_episode("selfex", config, seed, options={"repertoires": pre.repertoires}, observers=[inproc])
    env = CreatureEnv(config)
    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)})
    tcp = _OutsideStepClock(lambda: [p.pid for p in pool.processes.procs.values()])
    runner = EpisodeRunner(env, pool, observers=[tcp])
    start = time.perf_counter()
    result = runner.run("selfex", seed)
    total = time.perf_counter() - start
    env.close()
    assert result.failure is None, result.failure
    assert inproc.intervals == tcp.intervals, "the two runs differ"
    (in_wall, in_cpu), (tcp_wall, tcp_cpu) = inproc.per_interval(), tcp.per_interval()
    return {"in_wall": in_wall, "tcp_wall": tcp_wall, "in_cpu": in_cpu, "tcp_cpu": tcp_cpu,
            "fixed": total - (tcp.end_at - tcp.reset_at)}  # start, connect, link; Stop and exit


def timed_joined(config: CreatureConfig, pre, seed: int, secret_file: Path, address: tuple[str, int],
                 unit_command: Callable[[int, int], list[str]]) -> tuple[_OutsideStepClock, dict]:
    """Times one run whose units join over TLS: the environment here, listening at ``address``;
    ``unit_command(k, port)`` is unit k's command line, the environment listening on ``port``."""
    units: list[subprocess.Popen] = []
    lines: list[str] = []
    listen = Listen(address, read_secret_file(secret_file), tls_config(address[0]))
    pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, listen=listen, connect_timeout=120,
                       log=lines.append, on_listening=lambda port: units.extend(
                           subprocess.Popen(unit_command(k, port), stdout=subprocess.DEVNULL)
                           for k in range(config.n_units)))
    clock = _OutsideStepClock(lambda: [p.pid for p in units])  # ip netns exec execs the unit: the same pid
    env = CreatureEnv(config)
    try:
        result = EpisodeRunner(env, pool, observers=[clock]).run("selfex", seed)
    finally:
        env.close()
        for process in units:
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    assert result.failure is None, (result.failure, lines[-5:])
    return clock, result.to_json()


def unit_argv(k: int, join: str, secret_file: Path, pre, listen: str, advertise: str | None = None) -> list[str]:
    """``selfex unit`` for unit k of the benchmark's creature."""
    return [*CLI, "unit", "--join", join, "--unit", f"unit_{k}", "--secret-file", str(secret_file),
            "--repertoires", str(pre.cache_path), "--listen", listen, *(["--advertise", advertise] if advertise else [])]


def transports(intervals: int, pairs: int, cache_dir: Path) -> float:
    """The 10-unit rows of every transport, interleaved; returns TLS's share of the spawned tcp overhead (CPU)."""
    n = 10
    config = physics(n, intervals)
    pre = run_pre_experiment(config, settings=PreExperimentConfig(intervals_per_pattern=10), cache_dir=cache_dir)
    secret_file = cache_dir / "bench.secret"
    if not secret_file.exists():
        create_secret_file(secret_file)
    why_not = netns_unavailable()
    hosts = proxies = None
    if why_not is None:
        hosts = Hosts([f"unit_{k}" for k in range(n)])
        address = hosts.addresses
        proxies = [FaultProxy((HUB_ADDRESS, ENV_PROXY + k), (HUB_ADDRESS, PORT), latency=0.02, seed=k,
                              in_thread=hosts.enter_hub).start() for k in range(n)]
        proxies += [FaultProxy((HUB_ADDRESS, LISTENER_PROXY + k), (address[f"unit_{k}"], PORT), latency=0.02,
                               seed=n + k, in_thread=hosts.enter_hub).start() for k in range(n)]
    runs: dict[str, list[tuple[float, float]]] = {}

    def keep(mode: str, clock: _OutsideStepClock, result: dict, reference: dict) -> None:
        assert result == reference, f"{mode}: the run differs from the in-process one"
        runs.setdefault(mode, []).append(clock.per_interval())

    try:
        for seed in range(pairs):
            clock = _OutsideStepClock()
            reference = run_episode("selfex", config, seed, options={"repertoires": pre.repertoires},
                                    observers=[clock]).to_json()
            runs.setdefault("in-process", []).append(clock.per_interval())
            for tls in (False, True) if seed % 2 == 0 else (True, False):  # the order alternates
                env = CreatureEnv(config)
                pool = ProcessPool("selfex", {"repertoires": str(pre.cache_path)}, tls=tls)
                clock = _OutsideStepClock(lambda: [p.pid for p in pool.processes.procs.values()])
                keep(f"tcp, spawned, {'TLS' if tls else 'plaintext'}, 127.0.0.1", clock,
                     EpisodeRunner(env, pool, observers=[clock]).run("selfex", seed).to_json(), reference)
                env.close()
            keep("tcp, joined, TLS, 127.0.0.1", *timed_joined(
                config, pre, seed, secret_file, ("127.0.0.1", 0),
                lambda k, port: unit_argv(k, f"127.0.0.1:{port}", secret_file, pre, "127.0.0.1:0")), reference)
            if hosts is None:
                continue
            with hosts.in_hub():  # the environment's sockets in the hub; the units each on a host of its own
                keep("tcp, joined, TLS, namespaces", *timed_joined(
                    config, pre, seed, secret_file, (HUB_ADDRESS, 0), lambda k, port: hosts.command(
                        f"unit_{k}", unit_argv(k, f"{HUB_ADDRESS}:{port}", secret_file, pre,
                                               f"{address[f'unit_{k}']}:0"))), reference)
                keep("tcp, joined, TLS, namespaces, 20 ms", *timed_joined(
                    config, pre, seed, secret_file, (HUB_ADDRESS, PORT), lambda k, port: hosts.command(
                        f"unit_{k}", unit_argv(k, f"{HUB_ADDRESS}:{ENV_PROXY + k}", secret_file, pre,
                                               f"{address[f'unit_{k}']}:{PORT}",
                                               f"{HUB_ADDRESS}:{LISTENER_PROXY + k}"))), reference)
    finally:
        for proxy in proxies or []:
            proxy.close()
        if hosts is not None:
            hosts.close()
    print(f"\n10 units, {pairs} interleaved rounds, each run equal to the in-process one; ms per interval "
          f"outside env.step, medians (overhead: over in-process)")
    print(f"{'transport':<38} {'wall':>8} {'overhead':>8} {'CPU':>8} {'overhead':>8}   wall per round")
    medians = {mode: (statistics.median(w for w, _ in r) * 1e3, statistics.median(c for _, c in r) * 1e3)
               for mode, r in runs.items()}
    base_wall, base_cpu = medians["in-process"]
    for mode, (wall, cpu) in medians.items():
        print(f"{mode:<38} {wall:>8.2f} {wall - base_wall:>8.2f} {cpu:>8.2f} {cpu - base_cpu:>8.2f}   "
              + ", ".join(f"{w * 1e3:.1f}" for w, _ in runs[mode]))
    if why_not is not None:
        print(f"namespace rows skipped: {why_not}")
    print(f"load average now {os.getloadavg()[0]:.1f}")
    plain_wall, plain_cpu = medians["tcp, spawned, plaintext, 127.0.0.1"]
    paired = [(t - p) * 1e3 for (_, t), (_, p) in zip(runs["tcp, spawned, TLS, 127.0.0.1"],
                                                       runs["tcp, spawned, plaintext, 127.0.0.1"])]
    print("spawned TLS minus plaintext, CPU ms per interval, round by round: "
          + ", ".join(f"{d:+.2f}" for d in paired) + f" (median {statistics.median(paired):+.2f})")
    for mode in ("tcp, joined, TLS, 127.0.0.1", "tcp, spawned, TLS, 127.0.0.1"):  # the last: TLS alone
        tls_wall, tls_cpu = medians[mode]
        wall_share = (tls_wall - plain_wall) / (plain_wall - base_wall)
        cpu_share = (tls_cpu - plain_cpu) / (plain_cpu - base_cpu)
        verdict = "meets" if cpu_share <= 0.20 else "misses"
        print(f"{mode} over the spawned plaintext run: {cpu_share:+.0%} CPU ({tls_cpu - plain_cpu:+.2f} ms) and "
              f"{wall_share:+.0%} wall ({tls_wall - plain_wall:+.2f} ms) on the tcp overhead at 10 units"
              + (f" ({verdict} the 20 % target, on CPU)" if "spawned" in mode else ""))
    return cpu_share


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--units", type=int, nargs="*", default=[10, 20, 50])
    parser.add_argument("--intervals", type=int, default=30)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--no-tls", action="store_true", help="skip the 10-unit rows of the runs that join")
    parser.add_argument("--cache-dir", type=Path, default=Path(tempfile.gettempdir()) / "selfex-bench-tcp")
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; {args.intervals} intervals per run, "
          f"{args.pairs} interleaved pairs, medians; ms per interval outside env.step")
    print(f"{'units':>5}  {'wall: in-proc':>13} {'tcp':>7} {'overhead':>8}  "
          f"{'CPU: in-proc':>12} {'tcp':>7} {'overhead':>8}  {'tcp start+stop s':>16}")
    figures = {}
    for n in args.units:
        config = physics(n, args.intervals)
        pre = run_pre_experiment(config, settings=PreExperimentConfig(intervals_per_pattern=10),
                                 cache_dir=args.cache_dir)
        pairs = [timed_pair(config, pre, seed) for seed in range(args.pairs)]

        def median(f):
            return statistics.median(f(p) for p in pairs) * 1e3

        wall = median(lambda p: p["tcp_wall"] - p["in_wall"])
        cpu = median(lambda p: p["tcp_cpu"] - p["in_cpu"])
        figures[n] = (wall, cpu)
        print(f"{n:>5}  {median(lambda p: p['in_wall']):>13.2f} {median(lambda p: p['tcp_wall']):>7.2f} {wall:>8.2f}  "
              f"{median(lambda p: p['in_cpu']):>12.2f} {median(lambda p: p['tcp_cpu']):>7.2f} {cpu:>8.2f}  "
              f"{median(lambda p: p['fixed'] / 1e3):>16.2f}   wall overhead per pair: "
              + ", ".join(f"{(p['tcp_wall'] - p['in_wall']) * 1e3:.1f}" for p in pairs), flush=True)
    print(f"load average now {os.getloadavg()[0]:.1f}")
    if 10 in figures:
        wall, cpu = figures[10]
        verdict = "meets" if wall <= 5.0 else "misses"
        print(f"tcp overhead at 10 units: {wall:.2f} ms wall per interval ({verdict} the 5 ms target), "
              f"{cpu:.2f} ms CPU")
    if not args.no_tls:
        transports(args.intervals, args.pairs, args.cache_dir)


if __name__ == "__main__":
    main()
