"""The ``selfex`` command line: global options, then one sub-command per module of this package."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from selfex_marl.cli.help import ALIASES, COMMANDS, HelpFormatter, aliases_of, plain
from selfex_marl.processes import exit_status, sigterm_as_interrupt

if TYPE_CHECKING:
    from selfex_marl.agents.config import SelfExConfig

DESCRIPTION = ("A chain of cubes in MuJoCo driven by SelfEx, the decentralised idiotypic-network controller of "
               "Capodieci, Hart & Cabri (ALIFE 14), against the paper's pre-coded movement patterns. "
               "Start with: selfex demo.")
"""What ``selfex --help`` says first."""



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


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Returns the ``selfex`` parser: every command listed, ``command``'s module imported and its
    options defined (each module registers its sub-command with ``add_parser`` and runs it with
    ``main(args, physics)``); the other commands' modules stay unimported."""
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
        "--selfex-config", metavar="FILE", type=Path, dest="selfex_config_file",
        help="SelfEx's constants from a JSON file: a best.json of selfex search, or {field: value}; "
             "--selfex overrides apply on top",
    )
    parser.add_argument(
        "--allow-version-mix", action="store_true",
        help="add to a study or --out folder made with other MuJoCo or numpy versions (refused by default)",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, title="commands", metavar="COMMAND")
    for name, (module, summary) in COMMANDS.items():
        if name == command:
            importlib.import_module(f"selfex_marl.cli.{module}").add_parser(subparsers)
        else:
            subparsers.add_parser(name, help=summary, aliases=aliases_of(name))
    return parser


class _Printed(logging.Handler):
    """Prints a log record's message to whatever ``sys.stdout`` is when it comes (tests replace it)."""

    def emit(self, record: logging.LogRecord) -> None:
        print(self.format(record), flush=True)


def _print_progress_notes() -> None:
    """Prints the package's INFO log lines (e.g. where SelfEx's pre-experiment cache is) as plain output."""
    logger = logging.getLogger("selfex_marl")
    if not any(isinstance(handler, _Printed) for handler in logger.handlers):
        logger.addHandler(_Printed())
        logger.setLevel(logging.INFO)


def _command_in(argv: Sequence[str]) -> str | None:
    """The sub-command ``argv`` names (the first word that is one, or an alias of one), or None."""
    return next((ALIASES.get(word, word) for word in argv if word in COMMANDS or word in ALIASES), None)


def _selfex_config(args: argparse.Namespace) -> SelfExConfig:
    """SelfEx's constants: ``--selfex-config FILE`` (a best.json's ``"selfex"``, or the fields
    themselves), then the ``--selfex`` overrides."""
    from selfex_marl.agents.config import SelfExConfig
    from selfex_marl.cli.arguments import read_selfex_fields

    values = ({} if args.selfex_config_file is None else
              read_selfex_fields(args.selfex_config_file, "--selfex-config", bare=True))
    return SelfExConfig.from_dict({**values, **dict(args.selfex)})


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``selfex`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser(_command_in(argv)).parse_args(argv)
    except SystemExit as exc:  # --help, or a bad argument (argparse printed why): return its status
        return int(exc.code or 0)
    from selfex_marl.config import ConfigError, CreatureConfig  # numpy: not for --help
    from selfex_marl.envs.engines import EngineMissing
    from selfex_marl.provenance import set_command

    set_command(["selfex", *argv])
    _print_progress_notes()
    try:
        with sigterm_as_interrupt(), warnings.catch_warnings():  # SIGTERM handled like Ctrl-C, exit 143
            # a warning (e.g. a pre-experiment cache being rebuilt) as one line naming the command
            warnings.showwarning = lambda message, *_, **__: print(
                f"selfex {args.command}: warning: {message}", file=sys.stderr)
            physics = CreatureConfig.from_kwargs(**dict(args.physics))
            args.selfex_config = _selfex_config(args)
            return args.handler(args, physics)
    except (ConfigError, ValueError, OSError, EngineMissing) as exc:
        print(f"selfex {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as interrupt:
        status = exit_status(interrupt)
        print(f"selfex {args.command}: {'terminated' if status != 130 else 'interrupted'}", file=sys.stderr)
        return status

