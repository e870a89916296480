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

Target: tcp adds <= 5 ms wall per interval at 10 units. The last line is the 10-unit figure.

    .venv/bin/python benchmarks/bench_tcp.py [--units 10 20 50] [--intervals 30] [--pairs 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import psutil

from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.process_pool import ProcessPool
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.pre_experiment import (
    PreExperimentConfig,
    run_pre_experiment,
)
from selfex_marl.runtime import EpisodeObserver, EpisodeRunner, run_episode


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--units", type=int, nargs="+", default=[10, 20, 50])
    parser.add_argument("--intervals", type=int, default=30)
    parser.add_argument("--pairs", type=int, default=3)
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


if __name__ == "__main__":
    main()
