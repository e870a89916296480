"""The ``selfex`` command line: global options, then one sub-command per module of this package."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from dataclasses import fields

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli import (
    baselines,
    calibrate,
    check_decentralised,
    demo,
    pre_experiment,
    reproduce,
    run,
    search,
    upper_bound,
    walls,
)
from selfex_marl.cli.arguments import HelpFormatter, plain
from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.processes import exit_status, sigterm_as_interrupt

DESCRIPTION = ("A chain of cubes in MuJoCo driven by SelfEx, the decentralised idiotypic-network controller of "
               "Capodieci, Hart & Cabri (ALIFE 14), against the paper's pre-coded movement patterns. "
               "Start with: selfex demo.")
"""What ``selfex --help`` says first."""

COMMANDS = (demo, baselines, run, check_decentralised, pre_experiment, calibrate, reproduce, search, upper_bound, walls)
"""Modules that register a sub-command with ``add_parser`` and run it with ``main(args, config)``."""


def _override(text: str) -> tuple[str, object]:
    """Parses ``FIELD=VALUE``: an int, a float, true/false, none, or else a string."""
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    words = {"true": True, "false": False, "none": None}
    if value.lower() in words:
        return key, words[value.lower()]
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def selfex_config_from(overrides: Sequence[tuple[str, object]]) -> SelfExConfig:
    """Builds a :class:`SelfExConfig` from ``--selfex`` overrides, naming any unknown field."""
    known = {f.name for f in fields(SelfExConfig)}
    unknown = sorted({key for key, _ in overrides} - known)
    if unknown:
        raise ConfigError(f"unknown SelfEx config field(s) {unknown}; known: {sorted(known)}")
    return SelfExConfig(**dict(overrides))


def build_parser() -> argparse.ArgumentParser:
    """Returns the parser of every sub-command."""
    parser = argparse.ArgumentParser(
        prog="selfex", formatter_class=HelpFormatter, description=plain(DESCRIPTION),
        epilog="examples:\n  selfex demo\n  selfex --physics n_units=5 run --intervals 20 --rrd out/five.rrd\n"
               "  selfex --selfex k_ext=0 run   # the internal network only\n"
               "  selfex COMMAND --help         # each command's options and an example",
    )
    parser.add_argument(
        "--physics", metavar="FIELD=VALUE", action="append", type=_override, default=[],
        help="override a CreatureConfig field, e.g. --physics force_scale=12 (repeatable)",
    )
    parser.add_argument(
        "--selfex", metavar="FIELD=VALUE", action="append", type=_override, default=[],
        help="override a SelfExConfig field, e.g. --selfex k_ext=0 or --selfex roulette_k=none (repeatable)",
    )
    parser.add_argument(
        "--allow-version-mix", action="store_true",
        help="add to a study or --out folder made with other MuJoCo or numpy versions (refused by default)",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, title="commands", metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``selfex`` console script."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help, or a bad argument (argparse printed why): return its status
        return int(exc.code or 0)
    try:
        with sigterm_as_interrupt(), warnings.catch_warnings():  # SIGTERM handled like Ctrl-C, exit 143
            # a warning (e.g. a pre-experiment cache being rebuilt) as one line naming the command
            warnings.showwarning = lambda message, *_, **__: print(
                f"selfex {args.command}: warning: {message}", file=sys.stderr)
            config = CreatureConfig.from_kwargs(**dict(args.physics))
            args.selfex_config = selfex_config_from(args.selfex)
            return args.handler(args, config)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"selfex {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as interrupt:
        status = exit_status(interrupt)
        print(f"selfex {args.command}: {'terminated' if status != 130 else 'interrupted'}", file=sys.stderr)
        return status

