"""``selfex ensemble``: the command line of :mod:`selfex_marl.experiments.ensemble.study`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    add_start_noise,
    best_selfex,
    check_start_noise_alone,
    executor_from,
    path_argument,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.calibration.constants import SEARCH_SPACE
from selfex_marl.experiments.ensemble import study as ensemble
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import PACKAGE_ROOT

CANDIDATES = PACKAGE_ROOT.parent / "docs" / "results" / "calibration"
"""Where a checkout keeps the calibration's candidates (``candidate50_*.json``)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``ensemble`` command."""
    parser = add_command(
        subparsers, "ensemble", description=ensemble.__doc__,
        examples=["selfex ensemble --out out/ensemble --best docs/results/search/best.json",
                  "selfex ensemble --out out/ensemble --members defaults,candidate-B --runs 10   # two physics",
                  "selfex --physics n_units=3 ensemble --out out/tiny --runs 2 --intervals 2 --members defaults"],
    )
    add_settings(parser, ensemble.Settings, {"runs": Reads(int), "intervals": Reads(int)})
    add_start_noise(parser, ensemble.Settings)
    add_settings(parser, ensemble.Settings, {"best": Reads(best_selfex, metavar="FILE")})
    parser.add_argument("--members", metavar="KEY,...", type=lambda text: [k for k in text.split(",") if k],
                        help="run only these physics (default: all; their keys are listed when one is wrong)")
    parser.add_argument("--candidates", type=Path, nargs="+", metavar="FILE",
                        help=f"calibration candidates (default: {CANDIDATES}/candidate50_*.json)")
    parser.add_argument("--verdict", type=Path, metavar="FILE",
                        help="a verdict.json of selfex reproduce: write the headline per physics into its "
                             "'ensemble' entry")
    add_executor_arguments(parser)
    add_cache_dir(parser)
    parser.add_argument("--out", type=path_argument, required=True,
                        help="output folder (created if missing): runs per MuJoCo version and physics, "
                             "ensemble.json, ensemble.md")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex ensemble`` (:func:`~selfex_marl.experiments.ensemble.study.run`) and prints its table."""
    check_start_noise_alone(args)
    settings = settings_from(ensemble.Settings, args)
    candidates = args.candidates or sorted(CANDIDATES.glob("candidate50_*.json"))
    if not candidates:
        raise ValueError(f"no calibration candidates in {CANDIDATES}: pass --candidates FILE ...")
    members = ensemble.members(settings.on(physics), candidates, [searched.name for searched in SEARCH_SPACE])
    keys = [m.key for m in members]
    unknown = sorted(set(args.members or []) - set(keys))
    if unknown:
        raise ValueError(f"--members: unknown {unknown}; the physics are {', '.join(keys)}")
    chosen = [m for m in members if args.members is None or m.key in args.members]
    verdict = None if args.verdict is None else ensemble.read_verdict(args.verdict)  # checked before any run
    try:
        result = ensemble.run(args.out, chosen, members, args.selfex_config, settings, executor_from(args),
                              allow_version_mix=args.allow_version_mix)
    except KeyboardInterrupt as interrupt:
        print(f"{describe(interrupt)}: the runs finished so far are saved under {args.out}; "
              f"run the same command again to finish", file=sys.stderr)
        return exit_status(interrupt)
    if verdict is not None:
        ensemble.add_to_verdict(args.verdict, verdict, result)
    print((args.out / "ensemble.md").read_text())
    print(f"wrote {args.out}/ensemble.md, ensemble.json" + (f" and {args.verdict}'s 'ensemble'" if args.verdict else "")
          + f" ({result['wall_seconds']:.0f} s wall, {result['runs_computed']} runs computed)")
    for line in [*result["errors"], *result["left_out"]]:
        print(f"warning: {line}", file=sys.stderr)
    return 1 if result["errors"] else 0
