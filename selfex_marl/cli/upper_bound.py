"""``selfex upper-bound``: the command line of :mod:`selfex_marl.experiments.upper_bound`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selfex_marl.cli.arguments import add_cache_dir, add_command, add_executor_arguments, executor_from, positive_int
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments import upper_bound
from selfex_marl.experiments.run_store import prepare_out
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import write_result


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``upper-bound`` command."""
    parser = add_command(
        subparsers, "upper-bound",
        description=upper_bound.__doc__,
        examples=["selfex upper-bound --out out/upper-bound --evaluations 120 --workers 2",
                  "selfex upper-bound --out out/upper-bound-forces --mode forces --start out/upper-bound/upper_bound.json"],
    )
    parser.add_argument("--mode", choices=upper_bound.MODES, default="columns", help="what each unit's controller is")
    parser.add_argument("--evaluations", type=positive_int, default=120, help="simulated runs at most")
    parser.add_argument("--intervals", type=positive_int, default=50, help="intervals per run")
    parser.add_argument("--seed", type=int, default=0, help="seeds CMA-ES")
    parser.add_argument("--start", type=Path, help="forces mode: start from the best of this upper-bound JSON")
    add_cache_dir(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder: upper_bound.json and runs/")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex upper-bound``."""
    if args.start is not None and args.mode != "forces":
        raise ValueError("--start needs --mode forces")
    start = None if args.start is None else upper_bound.read_best(args.start, config.n_units, "--start")["forces"]
    runs_dir = prepare_out(args.out, args.allow_version_mix)
    with executor_from(args) as executor:
        print(f"upper bound ({args.mode}): at most {args.evaluations} runs on {executor.describe()}")
        try:
            result = upper_bound.search(config, executor, runs_dir, mode=args.mode, evaluations=args.evaluations,
                            intervals=args.intervals, seed=args.seed, start=start, cache_dir=args.cache_dir)
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: the runs so far are in {runs_dir}; the same command resumes",
                  file=sys.stderr)
            return exit_status(interrupt)
    write_result(args.out / "upper_bound.json", result, config)
    best = result["best"]
    print(f"best fixed mix: EnC_tot {best['energy']:.2f}, avgΔS {best['avg_delta_s']:.4f} "
          f"after {result['evaluations']} runs; units play {best['assignment'] or 'free forces'}")
    print(f"wrote {args.out / 'upper_bound.json'}")
    return 0
