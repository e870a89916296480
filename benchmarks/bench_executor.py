"""Runs per minute of the executor: local processes and Ray, with 1 and 2 workers.

Each configuration plays the same batch of SelfEx runs (default 8 seeds x 50 intervals,
the search's unit of work) through ``run_specs``; a warm-up run per executor is not
counted (process spawn, Ray start). Prints one line per configuration.

    .venv/bin/python benchmarks/bench_executor.py [--runs 8] [--intervals 50] [--no-ray]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.executor import LocalExecutor, RayExecutor
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.experiments.common.run_store import run_specs, RunSpec


def batch(runs: int, intervals: int, first_seed: int) -> list[RunSpec]:
    physics = replace(CreatureConfig(), max_intervals=intervals)
    pre = run_pre_experiment(physics, SelfExConfig())
    return [RunSpec("bench", "selfex", seed, intervals, "table", physics, SelfExConfig(), pre.key)
            for seed in range(first_seed, first_seed + runs)]


def runs_per_minute(executor, specs: list[RunSpec], folder: Path) -> float:
    warm = batch(executor.workers, 2, 1000)
    run_specs(executor, [(s, folder / f"warm-{s.seed}.json") for s in warm], None)
    started = time.perf_counter()
    _, errors = run_specs(executor, [(s, folder / f"{s.seed}.json") for s in specs], None)
    if errors:
        raise RuntimeError(errors[0])
    return len(specs) / (time.perf_counter() - started) * 60


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--intervals", type=int, default=50)
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args()
    specs = batch(args.runs, args.intervals, 0)
    kinds = [("local", LocalExecutor)] + ([] if args.no_ray else [("ray", RayExecutor)])
    for name, make in kinds:
        for workers in (1, 2):
            with tempfile.TemporaryDirectory() as folder, make(workers) as executor:
                rate = runs_per_minute(executor, specs, Path(folder))
            print(f"{name:5s} {workers} worker(s): {rate:.1f} runs/min ({args.runs} SelfEx runs x {args.intervals} intervals)",
                  flush=True)


if __name__ == "__main__":
    main()
