"""``selfex check-decentralised``: the decentralisation kit (:mod:`selfex_marl.testing`) on one controller."""

from __future__ import annotations

import argparse
from dataclasses import replace

from selfex_marl.cli.arguments import add_cache_dir, add_command, add_controller, controller_options, positive_int
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.registry import resolve_controller
from selfex_marl.testing import TRANSPORTS, DecentralisationError, check_decentralised


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``check-decentralised`` command."""
    parser = add_command(
        subparsers, "check-decentralised",
        description=__doc__ + "\n\nExit status 0 when every check passed, 1 when one failed (the message says "
                              "what the controller did), 2 on bad arguments. See docs/controllers.md.",
        examples=["selfex check-decentralised --controller selfex",
                  "selfex check-decentralised --controller mypackage.controller:make_agents --transport inprocess"],
    )
    add_controller(parser, required=True)
    parser.add_argument("--units", type=int, default=3, help="units of the creature (>= 3)")
    parser.add_argument("--intervals", type=positive_int, default=3, help="intervals per run")
    parser.add_argument("--transport", choices=TRANSPORTS, default="tcp",
                        help="tcp: also compare with one process per unit; inprocess: skip that")
    parser.add_argument("--jitter", type=float, default=0.5, metavar="SECONDS",
                        help="longest random delay of a command or message in the jitter run (0: skip that run)")
    parser.add_argument("--seed", type=int, default=0, help="the runs' seed")
    add_cache_dir(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex check-decentralised``: 0 when every check passed, 1 when one failed."""
    controller = resolve_controller(args.controller)
    physics = replace(physics, n_units=args.units)
    options = controller.prepare(physics, controller_options(controller, args))  # e.g. SelfEx's pre-experiment
    try:
        report = check_decentralised(args.controller, n_units=args.units, intervals=args.intervals,
                                     transport=args.transport, seed=args.seed, options=options, physics=physics,
                                     jitter=args.jitter)
    except DecentralisationError as exc:
        print(f"NOT decentralised: {args.controller}: {exc}")
        return 1
    print(report.summary())
    return 0

