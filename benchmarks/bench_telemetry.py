"""Telemetry overhead: a SelfEx episode recorded to an ``.rrd`` file against the same episode unrecorded.

What ``selfex run --rrd PATH`` adds to ``selfex run``: the recorder (opened, fed by the
runner's hooks at the default rate, closed) and the bus recording its traffic. Runs are
interleaved (plain, recorded, plain, recorded, ...) so drift in machine load hits both
alike; both use the same seed, so they simulate the same episode. The pre-experiment is
loaded (or run once) before timing, and ``import rerun`` happens once, outside the timing.
Each run is timed twice: wall clock, and the process's CPU time (every thread, so
rerun's file writer is counted). Prints the file size per simulated minute, the median
wall-clock ratio, then the median over pairs of recorded / plain CPU time as the last
line. Target: <= 1.25. The CPU ratio is the one to trust on a shared machine (other
processes' load moves wall times by 2x here), and it is the upper bound of the two: the
writer's threads can only make wall time overlap, never add CPU time that is not there.

    .venv/bin/python benchmarks/bench_telemetry.py [--pairs 5] [--intervals 50] [--cache-dir DIR]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.runtime import run_episode
from selfex_marl.telemetry import RunRecorder


def time_plain(config: CreatureConfig, repertoires, seed: int) -> tuple[float, float]:
    """``selfex run``: returns (wall s, CPU s)."""
    wall, cpu = time.perf_counter(), time.process_time()
    run_episode("selfex", config, seed, options={"repertoires": repertoires})
    return time.perf_counter() - wall, time.process_time() - cpu


def time_recorded(config: CreatureConfig, repertoires, seed: int, path: Path) -> tuple[float, float, int]:
    """``selfex run --rrd PATH``: returns (wall s, CPU s, steps)."""
    wall, cpu = time.perf_counter(), time.process_time()
    with RunRecorder(path, config, controller="selfex", seed=seed) as recorder:
        result = run_episode("selfex", config, seed, options={"repertoires": repertoires}, record_messages=True,
                             observers=[recorder])
    return time.perf_counter() - wall, time.process_time() - cpu, 2 * result.metrics.intervals


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--intervals", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache-dir", type=Path, help="pre-experiment cache folder")
    args = parser.parse_args()
    config = CreatureConfig(max_intervals=args.intervals)
    repertoires = run_pre_experiment(config, SelfExConfig(), cache_dir=args.cache_dir).repertoires
    wall_ratios, cpu_ratios = [], []
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.rrd"
        for _ in range(args.pairs):
            plain_wall, plain_cpu = time_plain(config, repertoires, args.seed)
            recorded_wall, recorded_cpu, steps = time_recorded(config, repertoires, args.seed, path)
            wall_ratios.append(recorded_wall / plain_wall)
            cpu_ratios.append(recorded_cpu / plain_cpu)
            print(f"plain {plain_wall:.3f} s wall {plain_cpu:.3f} s CPU  recorded {recorded_wall:.3f} s wall "
                  f"{recorded_cpu:.3f} s CPU  ratio wall {wall_ratios[-1]:.4f} CPU {cpu_ratios[-1]:.4f}")
        minutes = steps * config.t_eval / 2 / 60
        size = path.stat().st_size
        print(f"file: {size / 1e6:.3f} MB for {minutes:.2f} simulated min of {config.n_units} cubes: "
              f"{size / 1e6 / minutes:.3f} MB per simulated minute")
    print(f"recorded/plain wall-clock ratio (median of {args.pairs} pairs): {statistics.median(wall_ratios):.4f}")
    print(f"recorded/plain CPU-time ratio (median of {args.pairs} pairs): {statistics.median(cpu_ratios):.4f}")


if __name__ == "__main__":
    main()
