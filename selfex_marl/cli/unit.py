"""``selfex unit``: one unit's agent, joining a run that listens on another host (``selfex run --listen``)."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from selfex_marl.cli.arguments import add_command, json_object, path_argument
from selfex_marl.cli.tcp import address_argument, listen_argument, positive_seconds
from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.agent_process import UnitSettings, run_agent
from selfex_marl.distributed.auth import read_secret_file
from selfex_marl.distributed.tls import tls_config
from selfex_marl.runtime.registry import resolve_controller


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``unit`` command."""
    parser = add_command(
        subparsers, "unit",
        description="Runs one unit's agent (its controller, e.g. its SelfEx lymphnode) for a run that waits for its "
                    "units (selfex run --transport tcp --listen HOST:PORT): it connects to the environment over "
                    "TLS, proves it holds the run's secret, then links to its two neighbours wherever they are. "
                    "The run (seed, the controller's options, timeouts) comes from the environment; options of "
                    "this host (--repertoires, --controller-config) replace its own. See docs/distributed.md.",
        examples=["selfex unit --join 192.0.2.10:7000 --unit unit_3 --secret-file run.secret "
                  "--repertoires pre_experiment.npz"],
    )
    parser.add_argument("--join", metavar="HOST:PORT", type=address_argument, required=True,
                        help="where the environment listens (its selfex run --listen)")
    parser.add_argument("--unit", metavar="UNIT", required=True, help="this unit's id, e.g. unit_3")
    parser.add_argument("--secret-file", metavar="FILE", type=Path, required=True,
                        help="the run's secret, the file selfex run --listen made, copied here (mode 0600)")
    parser.add_argument("--controller", metavar="NAME", default="selfex",
                        help="the controller (as selfex run --controller); the environment refuses another")
    parser.add_argument("--listen", metavar="HOST:PORT", type=listen_argument, default=("0.0.0.0", 0),
                        help="where this unit listens for its neighbours (port 0: any free port)")
    parser.add_argument("--advertise", metavar="HOST:PORT", type=address_argument,
                        help="where its neighbours reach that listener, when not the listener's own address "
                             "(behind a NAT or a proxy)")
    parser.add_argument("--cert", metavar="PEM", type=path_argument, help="this unit's TLS certificate (with --key)")
    parser.add_argument("--key", metavar="PEM", type=path_argument, help="its private key (none given: one is made)")
    parser.add_argument("--ca", metavar="PEM", type=path_argument,
                        help="check the environment's and the neighbours' certificates against this authority "
                             "(none given: the run's secret vouches for them)")
    parser.add_argument("--repertoires", metavar="FILE", type=Path,
                        help="SelfEx: the pre-experiment file on this host (the run's, copied here)")
    parser.add_argument("--controller-config", metavar="JSON", type=json_object, default={},
                        help="options of this host that replace the run's (a JSON object)")
    parser.add_argument("--wait", metavar="S", type=positive_seconds, default=600.0,
                        help="seconds to wait for the run to start (every unit joined)")
    parser.add_argument("--timeout", metavar="S", type=positive_seconds, default=30.0,
                        help="seconds to reach the environment and the neighbours, and the longest silence "
                             "of a link once the run started before it counts as lost")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex unit``: the agent's exit status (0 after the run's end)."""
    resolve_controller(args.controller)  # an unknown or broken controller stops here
    secret = read_secret_file(args.secret_file)
    local = dict(args.controller_config)
    if args.repertoires is not None:
        local["repertoires"] = str(args.repertoires.resolve())
    settings = UnitSettings(args.unit, args.controller, args.join, listen=args.listen, advertise=args.advertise,
                            connect_timeout=args.timeout, idle_timeout=args.timeout, setup_timeout=args.wait,
                            local_options=local)
    tls = tls_config(args.listen[0], args.cert, args.key, args.ca)
    return asyncio.run(run_agent(settings, secret, tls))
