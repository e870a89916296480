"""The two engines side by side: a 50-interval pattern run, the cost per cube-step at 10 and
80 cubes, and pattern runs per minute, MuJoCo against Bullet in interleaved pairs.

Each figure is the median over ``--pairs`` (mujoco, bullet, mujoco, bullet, ...), so drift
in the machine's load hits both alike; CPU time of this process (``--cpu-time``) moves
less under other load than wall time. A cube-step is one physics step of one cube.

The last line is Bullet's per-cube-step cost over MuJoCo's at 10 cubes.

    .venv/bin/python benchmarks/bench_engines.py [--pairs 3] [--intervals 50] [--units 10 80] [--cpu-time]
"""

from __future__ import annotations

import argparse
import statistics
import time

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.patterns import pattern_actions

from bench_scaling import per_cube_step  # benchmarks/ is on the path of a script run from it

ENGINES = ("mujoco", "bullet")


def time_pattern(config: CreatureConfig, pattern: str, clock) -> float:
    """Seconds for one episode of ``pattern`` through ``env.step``."""
    env = CreatureEnv(config)
    env.reset(seed=0)
    forces = pattern_actions(pattern, config.n_units)
    start, step = clock(), 0
    while env.agents:
        env.step({a: forces[i, step % 2] for i, a in enumerate(env.possible_agents)})
        step += 1
    seconds = clock() - start
    env.close()
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3, help="interleaved pairs per figure (median)")
    parser.add_argument("--intervals", type=int, default=50, help="intervals of the pattern run")
    parser.add_argument("--units", type=int, nargs="+", default=[10, 80], help="chain lengths for the per-cube cost")
    parser.add_argument("--cost-intervals", type=int, default=2, help="intervals per run of the per-cube cost")
    parser.add_argument("--cpu-time", action="store_true", help="this process's CPU time, not wall time")
    args = parser.parse_args()
    clock = time.process_time if args.cpu_time else time.perf_counter
    kind = "CPU" if args.cpu_time else "wall"

    runs = {engine: [] for engine in ENGINES}
    for _ in range(args.pairs):
        for engine in ENGINES:
            runs[engine].append(time_pattern(CreatureConfig(engine=engine, max_intervals=args.intervals), "Type2", clock))
    for engine in ENGINES:
        seconds = statistics.median(runs[engine])
        print(f"{engine}: Type2 over {args.intervals} intervals, 10 cubes: {seconds:.2f} s {kind} "
              f"({60 / seconds:.1f} runs per minute)")

    cost = {}
    for n in args.units:
        for engine in ENGINES:
            config = CreatureConfig(engine=engine, n_units=n, max_intervals=args.cost_intervals)
            cost[engine, n] = statistics.median(
                per_cube_step(time_pattern(config, "Type2", clock), config) for _ in range(args.pairs))
        print(f"{n} cubes: µs per cube-step ({kind}): " + ", ".join(f"{e} {cost[e, n]:.2f}" for e in ENGINES))
    for engine in ENGINES:
        if len(args.units) > 1:
            first, last = args.units[0], args.units[-1]
            print(f"{engine}: per-cube cost at {last} cubes over {first}: {cost[engine, last] / cost[engine, first]:.2f}")
    print(f"bullet/mujoco per cube-step at {args.units[0]} cubes: "
          f"{cost['bullet', args.units[0]] / cost['mujoco', args.units[0]]:.2f}")


if __name__ == "__main__":
    main()
