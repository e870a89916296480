"""``selfex demo``: the quick start, the five patterns and SelfEx side by side with SelfEx recorded."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    controller_options,
    non_negative_int,
    path_argument,
    positive_int,
)
from selfex_marl.cli.progress import IntervalProgress, progress_bar
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.baselines import format_table
from selfex_marl.experiments.demo import CONTROLLERS, run_demo
from selfex_marl.experiments.common.paper import TABLE_2_SELFEX_STD
from selfex_marl.runtime.registry import resolve_controller
from selfex_marl.runtime.io import ensure_writable, write_result, write_text

ENGINE_NAMES = {"mujoco": "MuJoCo", "bullet": "Bullet"}
"""How the header names each engine."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``demo`` command."""
    parser = add_command(
        subparsers, "demo",
        description="Runs Table 1's five patterns and SelfEx on one seed, prints their EnC_tot and avgΔS beside "
                    "the paper's Table 2, and records the SelfEx run for rerun's viewer.",
        examples=["selfex demo", "selfex demo --intervals 50 --seed 1 --out out/demo-seed1"],
    )
    parser.add_argument("--intervals", type=positive_int, default=50,
                        help="intervals per run, each T_eval = 2 s simulated")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of every run (the environment and SelfEx)")
    parser.add_argument("--out", type=path_argument, default=Path("out/demo"),
                        help="folder for selfex.rrd (the recording), table.md and results.json")
    add_cache_dir(parser)
    parser.set_defaults(handler=main)


def viewer_command(rrd: Path) -> str:
    """The command that opens ``rrd``: the ``rerun`` installed beside this Python, else the one on PATH."""
    beside = Path(sys.executable).parent / "rerun"
    if not beside.exists() or shutil.which("rerun") == str(beside):
        return f"rerun {rrd}"
    viewer = os.path.relpath(beside) if beside.is_relative_to(Path.cwd()) else str(beside)
    return f"{viewer} {rrd}"


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex demo``."""
    rrd, table_path, json_path = (ensure_writable(args.out / name, "--out")
                                  for name in ("selfex.rrd", "table.md", "results.json"))
    print(f"selfex demo: Table 1's five patterns and SelfEx, {args.intervals} intervals each "
          f"({args.intervals * physics.t_eval:g} s simulated), seed {args.seed}, {physics.n_units} units, "
          f"on {ENGINE_NAMES[physics.engine]}")
    options = {name: controller_options(resolve_controller(name), args, strict=False) for name in CONTROLLERS}
    with progress_bar(args.intervals * len(CONTROLLERS), "demo") as bar:
        result = run_demo(physics, options, intervals=args.intervals, seed=args.seed, rrd=rrd,
                          observers=[IntervalProgress(bar)], on_start=bar.set_postfix_str)
    for problem in result.problems:
        print(problem, file=sys.stderr)
    table = "\n".join([
        f"Mean per interval over {args.intervals} intervals, seed {args.seed}; the paper's columns are "
        f"Table 2 (SelfEx: the mean of 10 runs, σ {TABLE_2_SELFEX_STD['energy']} and "
        f"{TABLE_2_SELFEX_STD['avg_delta_s']}).", "",
        format_table(result.rows), "",
    ])
    print(table)
    selfex = result.rows["SelfEx"]
    print(f"SelfEx: {selfex['mutations']['alpha']} α and {selfex['mutations']['beta']} β mutations, "
          f"{selfex['messages']} messages")
    write_text(table_path, table)
    write_result(json_path, result.rows, physics, args.selfex_config)
    print(f"wrote {table_path} and {json_path}")
    print(f"SelfEx recording: {rrd}\nopen it with: {viewer_command(rrd)}")
    print("the whole comparison (20 starts x seeds per controller, intervals, figures): selfex reproduce --out out/reproduce")
    return 1 if result.problems else 0
