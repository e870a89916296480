"""``selfex walls``: the command line of :mod:`selfex_marl.experiments.walls`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_executor_arguments,
    executor_from,
    positive_int,
    read_selfex_fields,
    seed_list,
)
from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.experiments import walls
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.experiments.run_store import CODE_PATHS, prepare_out
from selfex_marl.experiments.tables import header_lines
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import code_digest


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``walls`` command."""
    parser = add_command(
        subparsers, "walls",
        description=walls.__doc__,
        examples=["selfex walls --best out/search/best.json --seeds 10-19 --out out/walls --workers 2"],
    )
    parser.add_argument("--best", type=Path, help="a best.json of selfex search: its config runs too, as 'best'")
    parser.add_argument("--seeds", type=seed_list, default="10-19", help="seeds")
    parser.add_argument("--intervals", type=positive_int, default=190, help="intervals per run")
    parser.add_argument("--stuck-threshold", type=float, default=0.05,
                        help="avgΔS (cube edges) below which an interval at a wall counts as stuck")
    add_cache_dir(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder: walls.md, walls.json, walls.png, runs/")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex walls``."""
    configs = {"SelfEx default": args.selfex_config}
    if args.best is not None:
        configs["SelfEx best"] = read_best(args.best)
    runs_dir = prepare_out(args.out, args.allow_version_mix)
    pre = run_pre_experiment(config, args.selfex_config, cache_dir=args.cache_dir)
    plan = walls.plan(config, configs, args.seeds, args.intervals, pre.key, code_digest(CODE_PATHS))
    total = sum(len(specs) for specs in plan.values())
    executor = executor_from(args)
    print(f"walls: {total} runs of {args.intervals} intervals on {executor.describe()}")
    bar = tqdm(total=total, desc="walls", unit="run", file=sys.stderr, dynamic_ncols=True)
    try:
        with executor:
            records = walls.measure(executor, plan, runs_dir, args.cache_dir, lambda spec, record: bar.update(1))
    except KeyboardInterrupt as interrupt:
        print(f"{describe(interrupt)}: finished runs are in {runs_dir}; the same command resumes", file=sys.stderr)
        return exit_status(interrupt)
    finally:
        bar.close()
    settings = {"seeds": ", ".join(map(str, args.seeds)), "intervals": args.intervals,
                **{f"{label} SelfExConfig": ", ".join(f"`{k}={v}`" for k, v in vars_of(c).items())
                   for label, c in configs.items()}}
    walls.write(args.out, records, config, args.intervals, args.stuck_threshold, header_lines(config, settings))
    print((args.out / "walls.md").read_text().split("## Every run")[0])
    print(f"wrote {args.out}/walls.md, walls.json, walls.png")
    return 0


def read_best(path: Path) -> SelfExConfig:
    """The SelfEx config of a ``best.json`` of ``selfex search`` (its ``"selfex"`` object).

    Raises:
        ValueError: the file cannot be read, is not JSON, has no ``"selfex"`` object, or
            that names an unknown field or an invalid value; the message names ``--best``.
    """
    fields = read_selfex_fields(path, "--best", bare=False)
    try:
        return SelfExConfig.from_dict(fields)
    except ConfigError as exc:
        raise ValueError(f"--best {str(path)!r}: {exc}") from None


def vars_of(config: SelfExConfig) -> dict[str, object]:
    """The fields of ``config`` that differ from the defaults."""
    default = SelfExConfig()
    return {f: getattr(config, f) for f in config.__dataclass_fields__ if getattr(config, f) != getattr(default, f)}
