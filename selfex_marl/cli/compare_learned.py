"""``selfex compare-learned``: the command line of :mod:`selfex_marl.experiments.learned.comparison`."""

from __future__ import annotations

import argparse
import glob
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
    seed_list,
    seed_text,
)
from selfex_marl.cli.settings import Reads, add_settings, settings_from
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.fixed_mix import study as fixed_mix
from selfex_marl.experiments.learned import comparison
from selfex_marl.processes import describe, exit_status


def arm_argument(text: str) -> comparison.Arm:
    """``--arm NAME=FILE[,FILE...]``; a FILE with ``*``, ``?`` or ``[`` is a glob, its matches sorted."""
    name, sep, files = text.partition("=")
    if not sep or not files.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=FILE[,FILE...], got {text!r}")
    paths: list[str] = []
    for item in (part.strip() for part in files.split(",")):
        if not item:
            raise argparse.ArgumentTypeError(f"an empty file name in {text!r}")
        if any(mark in item for mark in "*?["):
            matched = sorted(glob.glob(item))
            if not matched:
                raise argparse.ArgumentTypeError(f"{item!r} matches no file")
            paths += matched
        else:
            paths.append(item)
    try:
        return comparison.Arm(name.strip(), tuple(Path(p) for p in paths))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--arm: ").removeprefix("--arm ")) from None


def length_list(text: str) -> tuple[int, ...]:
    """``--lengths 5,10,20`` (or ``none``)."""
    if text.strip().lower() == "none":
        return ()
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected cube counts like 5,10,20 or none, got {text!r}") from None


def length_text(lengths: tuple[int, ...]) -> str:
    return ",".join(map(str, lengths)) or "none"


def _name_or_none(text: str) -> str | None:
    return None if text.strip().lower() == "none" else text


def condition_list(text: str) -> tuple[str, ...]:
    """``--robustness fault,perturbed,walls`` (or ``none``)."""
    if text.strip().lower() == "none":
        return ()
    return tuple(part.strip() for part in text.split(","))


def condition_text(conditions: tuple[str, ...]) -> str:
    return ",".join(conditions) or "none"


def arena_argument(text: str) -> float | None:
    """``--small-arena 24`` (cube edges), or ``none``: the walls study's small arena."""
    if text.strip().lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a side in cube edges, or none, got {text!r}") from None


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``compare-learned`` command."""
    parser = add_command(
        subparsers, "compare-learned",
        description=comparison.__doc__,
        examples=["selfex compare-learned --arm 'communicating=out/learned/width4-seed*/policy.npz' "
                  "--arm 'silent=out/learned/width0-seed*/policy.npz' --best docs/results/search/best.json "
                  "--fixed-mix docs/results/upper_bound.json --out out/learned --workers 2   "
                  "# with PYTHONPATH=examples/phase_oscillator",
                  "selfex --physics n_units=3 compare-learned --arm a=p.npz --seeds 0,1 --intervals 2 "
                  "--budget-intervals 3 --lengths 3 --oscillator none --robustness none --out out/tiny   # a smoke test",
                  "selfex --physics n_units=3 compare-learned --arm a=p.npz --seeds 0,1 --intervals 3 "
                  "--budget-intervals 3 --lengths none --oscillator none --fault-unit 1 --fault-interval 1 "
                  "--out out/tiny   # the smoke test with the robustness section"],
    )
    add_settings(parser, comparison.Settings, {"arm": Reads(arm_argument, metavar="NAME=FILES", required=True,
                                                            repeat=True),
                                               "seeds": Reads(seed_list, seed_text), "intervals": Reads(int),
                                               "budget_intervals": Reads(int), "energy_limit": Reads(float),
                                               "lengths": Reads(length_list, length_text)})
    add_start_noise(parser, comparison.Settings)
    add_settings(parser, comparison.Settings, {"best": Reads(best_selfex, metavar="FILE"),
                                               "oscillator": Reads(_name_or_none, metavar="NAME")})
    add_settings(parser, comparison.Settings, {
        "robustness": Reads(condition_list, condition_text, metavar="CONDITIONS"), "fault_unit": Reads(int),
        "fault_interval": Reads(int), "perturbation_probability": Reads(float),
        "perturbation_strength": Reads(float), "small_arena": Reads(arena_argument, metavar="EDGES")})
    parser.add_argument("--fixed-mix", type=Path, metavar="FILE",
                        help="a fixed_mix.json of selfex fixed-mix (or docs/results/upper_bound.json): its best mix "
                             "found runs too, on the creature's length")
    add_cache_dir(parser)
    parser.add_argument("--out", type=path_argument, required=True,
                        help="output folder: comparison.json, comparison.md, training.png, runs/ (resumed from)")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex compare-learned`` (:func:`~selfex_marl.experiments.learned.comparison.compare`) and prints
    its tables."""
    check_start_noise_alone(args)
    mix = None if args.fixed_mix is None else fixed_mix.read_best(args.fixed_mix, physics.n_units,
                                                                  "--fixed-mix")["forces"]
    settings = settings_from(comparison.Settings, args, mix=mix)
    comparison.check_inputs(physics, settings)  # before the executor starts (Ray connects when made)
    try:
        result = comparison.compare(args.out, physics, args.selfex_config, settings, executor_from(args),
                                    allow_version_mix=args.allow_version_mix)
    except KeyboardInterrupt as interrupt:
        print(f"{describe(interrupt)}: finished runs are in {args.out / 'runs'}; the same command resumes",
              file=sys.stderr)
        return exit_status(interrupt)
    print((args.out / "comparison.md").read_text())
    print(f"wrote {args.out}/comparison.json, comparison.md" + (", training.png" if result["training_png"] else "")
          + f" ({result['wall_seconds']:.0f} s, {result['runs_computed']} runs computed, "
          f"{result['runs_reused']} reused)")
    return 0
