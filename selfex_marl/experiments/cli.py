"""The ``selfex`` command line: one sub-command per experiment module."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.experiments import baselines, calibration, pre_experiment, reproduce, run_command

COMMANDS = (baselines, run_command, pre_experiment, calibration, reproduce)
"""Modules that register a sub-command with ``add_parser`` and run it with ``main(args, config)``."""


def _physics_override(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def build_parser() -> argparse.ArgumentParser:
    """Returns the parser of every sub-command."""
    parser = argparse.ArgumentParser(prog="selfex", description=__doc__)
    parser.add_argument(
        "--physics", metavar="FIELD=VALUE", action="append", type=_physics_override, default=[],
        help="override a CreatureConfig field, e.g. --physics force_scale=12 (repeatable)",
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``selfex`` console script."""
    args = build_parser().parse_args(argv)
    try:
        config = CreatureConfig.from_kwargs(**dict(args.physics))
        return args.handler(args, config)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"selfex {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"selfex {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
