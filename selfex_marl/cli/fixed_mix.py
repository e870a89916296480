"""``selfex fixed-mix`` (earlier ``selfex upper-bound``): the command line of :mod:`selfex_marl.experiments.fixed_mix.study`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    add_start_noise,
    check_start_noise_alone,
    executor_from,
    path_argument,
    seed_list,
    seed_text,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.fixed_mix import study as fixed_mix
from selfex_marl.experiments.common.run_store import prepare_out
from selfex_marl.processes import describe, exit_status


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``fixed-mix`` command."""
    parser = add_command(
        subparsers, "fixed-mix",
        description=fixed_mix.__doc__,
        examples=["selfex fixed-mix --out out/fixed-mix --starts 100-104 --intervals 25 --workers 2",
                  "selfex fixed-mix --out out/fixed-mix-on --start docs/results/upper_bound.json   # from an earlier mix",
                  "selfex fixed-mix --out out/fixed-mix-travel --objective net_travel",
                  "selfex fixed-mix --out out/fixed-mix-forces --mode forces --start out/fixed-mix/fixed_mix.json"],
    )
    add_settings(parser, fixed_mix.Settings, {"mode": Reads(str, choices=fixed_mix.MODES),
                                              "objective": Reads(str, choices=fixed_mix.OBJECTIVES),
                                              "starts": Reads(seed_list, seed_text, "SEEDS")})
    add_start_noise(parser, fixed_mix.Settings)
    add_settings(parser, fixed_mix.Settings, {name: Reads(int) for name in
                                              ("evaluations", "min_evaluations", "intervals", "seed")})
    parser.add_argument("--start", type=Path, metavar="FILE",
                        help="CMA-ES starts from the best mix of this fixed_mix.json (or an earlier upper_bound.json), "
                             "run first (none given: every unit Type3)")
    add_cache_dir(parser)
    parser.add_argument("--out", type=path_argument, required=True,
                        help="output folder: fixed_mix.json, convergence.csv, convergence.png and runs/")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex fixed-mix`` (:func:`~selfex_marl.experiments.fixed_mix.study.search`); every input is
    checked before the first run."""
    check_start_noise_alone(args)
    settings = settings_from(fixed_mix.Settings, args)
    physics = settings.on(physics)
    start = None if args.start is None else fixed_mix.read_best(args.start, physics.n_units, "--start")
    if start is not None and settings.mode == "columns" and start["assignment"] is None:
        raise ValueError(f"--start {str(args.start)!r}: its best is free forces, not a mix of Table 1's columns; "
                         "give --mode forces")
    runs_dir = prepare_out(args.out, args.allow_version_mix)
    with executor_from(args) as executor:
        print(f"best fixed mix ({settings.mode}, maximising mean {settings.objective} over starts "
              f"{','.join(map(str, settings.starts))} at start noise {settings.start_noise:g}): at most "
              f"{settings.evaluations} evaluations on {executor.describe()}")
        try:
            result = fixed_mix.search(physics, executor, runs_dir, settings,
                                      start=None if start is None else start["forces"])
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: the runs so far are in {runs_dir}; the same command resumes",
                  file=sys.stderr)
            return exit_status(interrupt)
    paths = fixed_mix.write_outputs(args.out, result, physics)
    best, stop = result["best"], result["stop"]
    print(f"best fixed mix found: EnC_tot {best['energy']:.2f}, avgΔS {best['avg_delta_s']:.4f} "
          f"± {best['avg_delta_s_se']:.4f}, net travel {best['net_travel']:.4f} ± {best['net_travel_se']:.4f} "
          f"(mean ± standard error over {len(result['starts'])} starts); units play "
          f"{best['assignment'] or 'free forces'}")
    print(f"{stop['reason']} after {result['evaluations']} evaluations: the last quarter improved the best by "
          f"{stop['improvement_over_last_quarter']:.4g}, noise {stop['noise']:.4g}")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
