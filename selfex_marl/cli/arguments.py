"""What the sub-commands share: argument types, and help that explains itself."""

from __future__ import annotations

import argparse
import os
import re
import textwrap
from collections.abc import Sequence
from pathlib import Path

from selfex_marl.experiments.pre_experiment import CACHE_ENV
from selfex_marl.runtime.executor import Executor, make_executor

LOCAL_RAY = "local"
"""``--ray`` without an address: start a Ray instance on this machine."""

_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def positive_int(text: str) -> int:
    """An argparse ``type``: an int >= 1 (``--intervals``, ``--runs``, ...)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an int >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def plain(text: str, width: int = 88) -> str:
    """A docstring as terminal text: ````x```` and ``:role:`x``` become ``x``; long lines are wrapped."""
    text = _LITERAL.sub(r"\1", _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text)).strip()
    return "\n".join(textwrap.fill(line, width) if len(line) > width else line for line in text.splitlines())


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps descriptions and examples as written, and appends each option's default to its help.

    An option with no default (None, a false flag, an empty list) or a required one shows none.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" in text or not action.option_strings or action.required or default is None
                or default is argparse.SUPPRESS or default is False or default == []):
            return text
        return f"{text} (default: %(default)s)"


def add_command(subparsers: argparse._SubParsersAction, name: str, *, summary: str, examples: Sequence[str],
                description: str | None = None) -> argparse.ArgumentParser:
    """Adds sub-command ``name``: ``summary`` in ``selfex --help``, ``examples`` at the end of its own help.

    Args:
        subparsers: the ``selfex`` parser's sub-parsers.
        name: the sub-command.
        summary: one line for ``selfex --help`` (and the description, if none is given).
        examples: command lines shown under "examples:", each starting with ``selfex``.
        description: what ``selfex NAME --help`` says first (docstring markup is removed).
    """
    label = "example:" if len(examples) == 1 else "examples:"
    return subparsers.add_parser(
        name, help=summary, description=plain(description or summary), formatter_class=HelpFormatter,
        epilog="\n  ".join([label, *examples]),
    )


def add_cache_dir(parser: argparse.ArgumentParser) -> None:
    """Adds ``--cache-dir``, the pre-experiment's cache folder."""
    parser.add_argument("--cache-dir", type=Path, metavar="DIR",
                        help=f"pre-experiment cache folder (none given: ${CACHE_ENV}, else ~/.cache/selfex-marl)")


def seed_list(text: str) -> tuple[int, ...]:
    """An argparse ``type``: ``0,1,2`` or ``10-19`` (or both, comma-separated), distinct ints >= 0."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            low, sep, high = part.strip().partition("-")
            seeds += list(range(int(low), int(high) + 1)) if sep else [int(low)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds like 0,1,2 or 10-19, got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"seeds must be distinct ints >= 0, got {text!r}")
    return tuple(seeds)


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--workers`` and ``--ray [ADDRESS]`` (see :mod:`selfex_marl.runtime.executor`)."""
    parser.add_argument("--workers", type=positive_int, default=None,
                        help=f"runs at once (none given: all cores, {os.cpu_count()}; with --ray ADDRESS the cluster's CPUs)")
    parser.add_argument("--ray", nargs="?", const=LOCAL_RAY, default=None, metavar="ADDRESS",
                        help="run on Ray (pip install 'selfex-marl[ray]'): a local instance, or the cluster at ADDRESS")


def executor_from(args: argparse.Namespace) -> Executor:
    """The executor ``--workers`` and ``--ray`` ask for."""
    return make_executor(args.workers, "" if args.ray == LOCAL_RAY else args.ray)
