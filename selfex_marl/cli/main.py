"""The ``selfex`` command line: global options, then one sub-command per module of this package."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import fields

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli import baselines, calibrate, pre_experiment, reproduce, run
from selfex_marl.config import ConfigError, CreatureConfig

COMMANDS = (baselines, run, pre_experiment, calibrate, reproduce)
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
    parser = argparse.ArgumentParser(prog="selfex", description=__doc__)
    parser.add_argument(
        "--physics", metavar="FIELD=VALUE", action="append", type=_override, default=[],
        help="override a CreatureConfig field, e.g. --physics force_scale=12 (repeatable)",
    )
    parser.add_argument(
        "--selfex", metavar="FIELD=VALUE", action="append", type=_override, default=[],
        help="override a SelfExConfig field, e.g. --selfex k_ext=0 or --selfex roulette_k=none (repeatable)",
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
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
        config = CreatureConfig.from_kwargs(**dict(args.physics))
        args.selfex_config = selfex_config_from(args.selfex)
        return args.handler(args, config)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"selfex {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"selfex {args.command}: interrupted", file=sys.stderr)
        return 130

