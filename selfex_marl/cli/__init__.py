"""The ``selfex`` command line: argument parsing and one module per sub-command.

Each sub-command module registers its parser with ``add_parser(subparsers)`` and runs with
``main(args, physics)``; the work itself lives in :mod:`selfex_marl.experiments`,
:mod:`selfex_marl.runtime` and :mod:`selfex_marl.distributed`.
"""

from selfex_marl.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
