"""Argument types shared by the sub-commands."""

from __future__ import annotations

import argparse
import os

from selfex_marl.runtime.executor import Executor, make_executor

LOCAL_RAY = "local"
"""``--ray`` without an address: start a Ray instance on this machine."""


def positive_int(text: str) -> int:
    """An argparse ``type``: an int >= 1 (``--intervals``, ``--runs``, ...)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an int >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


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
                        help=f"runs at once (default all cores: {os.cpu_count()}; with --ray ADDRESS the cluster's CPUs)")
    parser.add_argument("--ray", nargs="?", const=LOCAL_RAY, default=None, metavar="ADDRESS",
                        help="run on Ray (pip install 'selfex-marl[ray]'): a local instance, or the cluster at ADDRESS")


def executor_from(args: argparse.Namespace) -> Executor:
    """The executor ``--workers`` and ``--ray`` ask for."""
    return make_executor(args.workers, "" if args.ray == LOCAL_RAY else args.ray)
