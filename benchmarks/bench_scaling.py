"""Cost against length: µs per cube-step of a bare ``mj_step`` loop and of ``env.step``.

For each length, the bare loop and the env run the same model with the same controls
(pattern Type2 stretched over the chain), interleaved (env, bare, env, bare, ...) so
drift in machine load hits both alike; each figure is the median over pairs. A
cube-step is one physics step of one cube: µs per step / n_units.

With ``--selfex-units``, it then times at each of those lengths the pre-experiment
(recomputed, not read from the cache) and a SelfEx episode, split into the time spent
in ``env.step`` (physics and the env's own Python) and the rest (lymphnodes, messages,
bus, runner).

The last line is the ratio of the bare loop's per-cube cost at the longest length to
that at the shortest. Target: <= 1.5; env/bare <= 1.05 at every length.

    .venv/bin/python benchmarks/bench_scaling.py --units 10 20 40 80 [--pairs 3] [--intervals 5]
        [--selfex-units 10 20 40] [--selfex-intervals 50] [--cpu-time]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import mujoco

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.runtime.runner import run_episode
from selfex_marl.patterns import pattern_actions

CLOCK = time.perf_counter


def time_env(config: CreatureConfig, forces) -> float:
    env = CreatureEnv(config)
    env.reset(seed=0)
    agents = env.possible_agents
    start = CLOCK()
    step = 0
    while env.agents:
        env.step({a: forces[i, step % 2] for i, a in enumerate(agents)})
        step += 1
    return CLOCK() - start


def time_bare(config: CreatureConfig, forces) -> float:
    model = CreatureEnv(config).model
    data = mujoco.MjData(model)
    controls = [forces[:, phase].ravel() for phase in (0, 1)]
    start = CLOCK()
    for step in range(2 * config.max_intervals):
        data.ctrl[:] = controls[step % 2]
        mujoco.mj_step(model, data, nstep=config.steps_per_phase)
    return CLOCK() - start


def per_cube_step(seconds: float, config: CreatureConfig) -> float:
    """µs per physics step per cube."""
    return seconds / (2 * config.max_intervals * config.steps_per_phase) / config.n_units * 1e6


class _StepTimer:
    """Wraps ``CreatureEnv.step`` to add up the time spent in it."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._step = CreatureEnv.step

    def __enter__(self) -> "_StepTimer":
        timer, original = self, self._step

        def step(env, actions):
            start = CLOCK()
            try:
                return original(env, actions)
            finally:
                timer.seconds += CLOCK() - start

        CreatureEnv.step = step
        return self

    def __exit__(self, *exc) -> None:
        CreatureEnv.step = self._step


def scaling(units: list[int], pairs: int, intervals: int) -> dict[int, float]:
    print("| cubes | bare µs/step | bare µs/cube-step | env µs/cube-step | env/bare |")
    print("|---:|---:|---:|---:|---:|")
    bare_per_cube = {}
    for n in units:
        config = CreatureConfig(n_units=n, max_intervals=intervals)
        forces = pattern_actions("Type2", n).astype("float32")
        envs, bares = [], []
        for _ in range(pairs):
            envs.append(time_env(config, forces))
            bares.append(time_bare(config, forces))
        env_s, bare_s = statistics.median(envs), statistics.median(bares)
        ratio = statistics.median(e / b for e, b in zip(envs, bares))
        bare_per_cube[n] = per_cube_step(bare_s, config)
        print(f"| {n} | {bare_per_cube[n] * n:.0f} | {bare_per_cube[n]:.2f} | {per_cube_step(env_s, config):.2f} "
              f"| {ratio:.3f} |", flush=True)
    return bare_per_cube


def selfex_costs(units: list[int], intervals: int) -> None:
    print()
    print(f"| cubes | pre-experiment s | SelfEx {intervals} intervals s | in env.step s | SelfEx's own s "
          "| own ms/interval |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n in units:
        config = CreatureConfig(n_units=n, max_intervals=intervals)
        with tempfile.TemporaryDirectory() as cache:
            start = CLOCK()
            repertoires = run_pre_experiment(config, cache_dir=Path(cache), refresh=True).repertoires
            pre_s = CLOCK() - start
        with _StepTimer() as timer:
            start = CLOCK()
            result = run_episode("selfex", config, 0, options={"repertoires": repertoires})
            total = CLOCK() - start
        if result.failure or result.metrics.physics_error:
            print(f"| {n} | SelfEx did not finish: {result.failure or result.metrics.physics_error} |")
            continue
        own = total - timer.seconds
        print(f"| {n} | {pre_s:.1f} | {total:.2f} | {timer.seconds:.2f} | {own:.2f} | {own / intervals * 1e3:.1f} |",
              flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--units", type=int, nargs="+", default=[10, 20, 40, 80])
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--intervals", type=int, default=5, help="intervals per timed run (default 5)")
    parser.add_argument("--selfex-units", type=int, nargs="*", default=[],
                        help="also time the pre-experiment and a SelfEx episode at these lengths")
    parser.add_argument("--selfex-intervals", type=int, default=50)
    parser.add_argument("--cpu-time", action="store_true",
                        help="time this process's CPU (time.process_time): robust on a loaded machine")
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.process_time if args.cpu_time else time.perf_counter
    bare = scaling(args.units, args.pairs, args.intervals)
    if args.selfex_units:
        selfex_costs(args.selfex_units, args.selfex_intervals)
    shortest, longest = min(args.units), max(args.units)
    print()
    print(f"per-cube cost at {longest} / at {shortest} units (bare mj_step): {bare[longest] / bare[shortest]:.3f}")


if __name__ == "__main__":
    main()
