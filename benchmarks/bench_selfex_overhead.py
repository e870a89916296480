"""Controller overhead: a SelfEx episode against the same episode driven by fixed forces.

SelfEx runs once to record the forces it applied. Then, interleaved in pairs, SelfEx runs
again and the recorded forces are replayed by pattern-like agents (a fixed force per
unit and step, no lymphnode, no messages) through the same runner. Both episodes have
identical physics, bit for bit, so the ratio isolates what SelfEx adds: lymphnodes,
messages and the bus. The last line is the median ratio over pairs. Target: <= 1.10.

    .venv/bin/python benchmarks/bench_selfex_overhead.py [--pairs 5] [--intervals 50] [--cpu-time]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from selfex_marl.agents.link import IntervalReport
from selfex_marl.agents.unit_agents import UnitAgent
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.runtime import EpisodeObserver, EpisodeRunner, InProcessPool, run_episode

CLOCK = time.perf_counter


class _ForceRecorder(EpisodeObserver):
    def __init__(self) -> None:
        self.forces: list[dict[str, np.ndarray]] = []

    def on_step(self, env, infos) -> None:
        self.forces.append({a: info["applied_force"].astype(np.float32) for a, info in infos.items()})


class _ReplayAgent(UnitAgent):
    """Plays back one unit's recorded forces, step by step, like a pattern plays its table."""

    def __init__(self, agent_id: str, forces: list[np.ndarray]) -> None:
        super().__init__(agent_id)
        self._forces = iter(forces)

    def act(self, observation):
        return next(self._forces)

    async def end_interval(self, command) -> IntervalReport:
        return IntervalReport()


def time_selfex(config, repertoires) -> tuple[float, object]:
    start = CLOCK()
    result = run_episode("selfex", config, 0, options={"repertoires": repertoires})
    return CLOCK() - start, result


def time_replay(config, forces) -> tuple[float, object]:
    agents = {a: _ReplayAgent(a, [step[a] for step in forces]) for a in forces[0]}  # the units, in chain order
    start = CLOCK()
    env = CreatureEnv(config)  # built inside the clock, as run_episode builds SelfEx's
    try:
        result = EpisodeRunner(env, InProcessPool(agents)).run("replay", 0)
    finally:
        env.close()
    return CLOCK() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--intervals", type=int, default=50)
    parser.add_argument("--cpu-time", action="store_true",
                        help="time this process's CPU (time.process_time): robust on a loaded machine")
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.process_time if args.cpu_time else time.perf_counter
    config = CreatureConfig(max_intervals=args.intervals)
    repertoires = run_pre_experiment(config).repertoires
    recorder = _ForceRecorder()
    reference = run_episode("selfex", config, 0, options={"repertoires": repertoires}, observers=[recorder])
    ratios, extra = [], []
    for _ in range(args.pairs):
        selfex_s, selfex_result = time_selfex(config, repertoires)
        replay_s, replay_result = time_replay(config, recorder.forces)
        assert all(a.tobytes() == b.tobytes() for a, b in zip(replay_result.positions, reference.positions)), \
            "the replay must reproduce SelfEx's physics exactly"
        ratios.append(selfex_s / replay_s)
        extra.append((selfex_s - replay_s) / args.intervals * 1e3)
        print(f"selfex {selfex_s:.3f} s  replay {replay_s:.3f} s  ratio {ratios[-1]:.4f}  "
              f"SelfEx extra {extra[-1]:.2f} ms/interval")
    print(f"SelfEx lymphnodes + bus: {statistics.median(extra):.2f} ms per interval ({config.n_units} units)")
    print(f"selfex/replay ratio (median of {args.pairs} pairs): {statistics.median(ratios):.4f}")


if __name__ == "__main__":
    main()
