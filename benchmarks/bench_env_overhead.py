"""Environment overhead: a 50-interval episode through ``env.step`` against a bare MuJoCo loop.

Both drive the same model with the same controls (pattern Type2); runs are interleaved
(env, bare, env, bare, ...) so drift in machine load hits both alike. Prints the median
over pairs of env-time / bare-time as the last line. Target: <= 1.05.

With ``--message-width W`` the env runs with its message channel on (every cube says
``W`` random floats to each neighbour every step, drawn before the clock starts) and the
bare loop is unchanged, so the ratio includes the channel. Target: at most 5 % above the
ratio without it at ``W = 8``.

    .venv/bin/python benchmarks/bench_env_overhead.py [--pairs 7] [--intervals 50] [--message-width 8]
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.patterns import pattern_actions


def time_env(config: CreatureConfig, forces) -> float:
    env = CreatureEnv(config)
    env.reset(seed=0)
    agents = env.possible_agents
    said = np.random.default_rng(0).uniform(-1, 1, (2, config.n_units, 2 * config.message_width)).astype("float32")
    actions = [{a: np.concatenate([forces[i, phase], said[phase, i]]) for i, a in enumerate(agents)}
               for phase in (0, 1)]
    start = time.perf_counter()
    step = 0
    while env.agents:
        env.step(actions[step % 2])
        step += 1
    return time.perf_counter() - start


def time_bare(config: CreatureConfig, forces) -> float:
    model = CreatureEnv(config).model
    data = mujoco.MjData(model)
    controls = [forces[:, phase].ravel() for phase in (0, 1)]
    start = time.perf_counter()
    for step in range(2 * config.max_intervals):
        data.ctrl[:] = controls[step % 2]
        mujoco.mj_step(model, data, nstep=config.steps_per_phase)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=7)
    parser.add_argument("--intervals", type=int, default=50)
    parser.add_argument("--message-width", type=int, default=0)
    args = parser.parse_args()
    config = CreatureConfig(max_intervals=args.intervals, message_width=args.message_width)
    forces = pattern_actions("Type2", config.n_units).astype("float32")
    ratios = []
    for _ in range(args.pairs):
        env_s, bare_s = time_env(config, forces), time_bare(config, forces)
        ratios.append(env_s / bare_s)
        print(f"env {env_s:.3f} s  bare {bare_s:.3f} s  ratio {ratios[-1]:.4f}")
    channel = f", message width {args.message_width}" if args.message_width else ""
    print(f"env/bare ratio (median of {args.pairs} pairs{channel}): {statistics.median(ratios):.4f}")


if __name__ == "__main__":
    main()
