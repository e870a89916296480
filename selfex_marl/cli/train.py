"""``selfex train``: the command line of :mod:`selfex_marl.experiments.learned.train`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_command,
    add_executor_arguments,
    add_start_noise,
    check_start_noise_alone,
    executor_from,
    positive_int,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.learned import train as learned
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import write_result

METHODS = ("cma",)


def _budget(text: str) -> float | None:
    """``--energy-budget``: a number, or ``none``."""
    return None if text.strip().lower() == "none" else float(text)


def _budget_text(budget: float | None) -> str:
    return "none" if budget is None else f"{budget:g}"


def _modified(path: Path) -> int | None:
    """``path``'s modification time in ns (None: there is none)."""
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return None


def _stored_record(path: Path) -> dict | None:
    """The training record in ``path`` without its provenance (None: no readable one)."""
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return {k: v for k, v in stored.items() if k != "provenance"} if isinstance(stored, dict) else None


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``train`` command."""
    parser = add_command(
        subparsers, "train",
        description=learned.__doc__,
        examples=["selfex train --method cma --out out/learned --generations 100 --workers 2",
                  "selfex train --method cma --out out/learned-silent --width 0 --generations 100 --workers 2",
                  "selfex train --out out/tiny --generations 2 --popsize 4 --episodes 1 --intervals 5   # a smoke test"],
    )
    parser.add_argument("--method", choices=METHODS, default="cma", help="how the shared weights are searched")
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder: policy.npz, training.json, checkpoint.npz (resumed from)")
    parser.add_argument("--generations", type=positive_int, default=100, help="CMA-ES generations in all")
    add_settings(parser, learned.TrainSettings, {
        "popsize": Reads(int), "episodes": Reads(int), "intervals": Reads(int), "hidden": Reads(int),
        "width": Reads(int), "sigma": Reads(float)})
    add_start_noise(parser, learned.TrainSettings)
    add_settings(parser, learned.TrainSettings, {
        "objective": Reads(str, choices=learned.OBJECTIVES),
        "energy_budget": Reads(_budget, _budget_text, metavar="E"), "seed": Reads(int)})
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex train``."""
    check_start_noise_alone(args)
    settings = settings_from(learned.TrainSettings, args)
    with executor_from(args) as executor:
        budget = ("no budget" if settings.energy_budget is None
                  else f"at most {settings.energy_budget:g} energy per cube and interval")
        print(f"train (cma): {args.generations} generations x {settings.population} candidates x "
              f"{settings.episodes} episodes of {settings.intervals} intervals, {physics.n_units} cubes, {budget}, "
              f"on {executor.describe()}")
        policy_before = _modified(args.out / "policy.npz")
        try:
            record = learned.train(physics, settings, args.generations, executor, args.out,
                                   allow_version_mix=args.allow_version_mix)
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: the finished generations are in {args.out / learned.CHECKPOINT}; "
                  "the same command resumes", file=sys.stderr)
            return exit_status(interrupt)
    written = [args.out / "policy.npz"] if _modified(args.out / "policy.npz") != policy_before else []
    if _stored_record(args.out / "training.json") != json.loads(json.dumps(record)):
        write_result(args.out / "training.json", record, physics, settings)
        written.append(args.out / "training.json")
    best = record["best"]
    runs = best["runs"]
    print(f"best (generation {best['generation']}): score {best['score']:.4f}; on its training episodes "
          f"EnC_tot {sum(r['energy'] for r in runs) / len(runs):.2f}, "
          f"net travel {sum(r['net_travel'] for r in runs) / len(runs):.4f}")
    if record["episodes_per_second"] is not None:
        print(f"{record['timed_generations']} generations timed: {record['wall_seconds']:.0f} s of wall time, "
              f"{record['episodes_per_second']:.2f} episodes per second")
    print(f"wrote {' and '.join(map(str, written))}" if written
          else f"{args.out} holds this training, finished: nothing written")
    print(json.dumps({"use": f"selfex run --controller learned --controller-config "
                             f"'{{\"policy\": \"{args.out / 'policy.npz'}\"}}'"}))
    return 0
