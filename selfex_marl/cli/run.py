"""``selfex run``: one episode of a controller (SelfEx, a pattern, or your own), measured interval by interval."""

from __future__ import annotations

import argparse
import contextlib
from dataclasses import replace
from functools import partial
from pathlib import Path

from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    add_controller,
    check_distinct_outputs,
    controller_options,
    non_negative_int,
    path_argument,
    positive_int,
)
from selfex_marl.cli.output import IntervalPrinter, print_summary, print_verification, write_messages
from selfex_marl.config import CreatureConfig
from selfex_marl.cli.tcp import listen_argument, positive_seconds
from selfex_marl.distributed.auth import create_secret_file, read_secret_file
from selfex_marl.distributed.process_pool import Listen, run_controller_tcp
from selfex_marl.distributed.tls import tls_config
from selfex_marl.distributed.twin import check_transport, compare_with_twin
from selfex_marl.runtime import EpisodeObserver, run_episode
from selfex_marl.runtime.io import ensure_writable, write_result
from selfex_marl.runtime.registry import resolve_controller

TRANSPORTS = ("inprocess", "tcp")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``run`` command."""
    parser = add_command(
        subparsers, "run",
        description="Runs one episode of SelfEx, of one of Table 1's patterns, or of any controller found by name "
                    "(docs/controllers.md) through the asyncio runner and prints EnC_tot and avgΔS per interval "
                    "and a summary.",
        examples=["selfex run --controller selfex --intervals 50 --seed 0 --rrd out/run.rrd",
                  "selfex run --controller Type3 --intervals 20 --json out/type3.json",
                  "selfex run --controller mypackage.controller:make_agents --controller-config '{\"gain\": 2}'",
                  "selfex run --transport tcp --inject-fault kill:unit_4@3",
                  "selfex run --controller mypackage.controller:make_agents --transport tcp --verify",
                  "selfex run --transport tcp --listen 192.0.2.10:7000 --secret-file run.secret --json run.json"],
    )
    add_controller(parser)
    parser.add_argument("--intervals", type=positive_int, default=50,
                        help="intervals to run, each T_eval = 2 s simulated")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="seeds the environment (perturbations) and the controller (SelfEx: its first roulette "
                             "selection)")
    parser.add_argument("--json", metavar="PATH", type=path_argument,
                        help="write the run's summary and per-interval measures")
    parser.add_argument("--messages", metavar="PATH", type=path_argument, help="write every message as a JSON line")
    parser.add_argument("--rrd", metavar="PATH", type=path_argument,
                        help="record the run for the rerun viewer (open with: rerun PATH)")
    add_cache_dir(parser)
    parser.add_argument("--repertoires", metavar="FILE", type=Path,
                        help="SelfEx: start from this pre-experiment file (a cache file selfex pre-experiment "
                             "wrote, maybe on another machine) instead of the pre-experiment (docs/reproducibility.md)")
    parser.add_argument("--transport", choices=TRANSPORTS, default="inprocess",
                        help="inprocess: one asyncio task per agent; tcp: one OS process per unit "
                             "(same result, see docs/distributed.md)")
    parser.add_argument("--inject-fault", metavar="KIND:AGENT@INTERVAL", action="append", default=[],
                        help="tcp only, repeatable: e.g. kill:unit_4@3 kills unit_4's process at the start of "
                             "interval 3; the unit turns passive and the run goes on")
    parser.add_argument("--listen", metavar="HOST:PORT", type=listen_argument,
                        help="tcp only: start no agent process; wait at HOST:PORT (over TLS) for the units to join "
                             "from any host (selfex unit --join HOST:PORT, docs/distributed.md)")
    parser.add_argument("--secret-file", metavar="FILE", type=Path,
                        help="with --listen: the secret the units must prove they hold; made (mode 0600) if absent, "
                             "then copy it to every unit's host")
    parser.add_argument("--cert", metavar="PEM", type=path_argument,
                        help="with --listen: the environment's TLS certificate (with --key)")
    parser.add_argument("--key", metavar="PEM", type=path_argument,
                        help="with --listen: its private key (none given: the run makes a certificate)")
    parser.add_argument("--wait", metavar="S", type=positive_seconds, default=600.0,
                        help="with --listen: seconds to wait for every unit to join and link")
    parser.add_argument("--unit-timeout", metavar="S", type=positive_seconds, default=15.0,
                        help="with --listen: seconds a unit may leave a command unanswered during the run before it "
                             "is lost (passive from then on, as a killed unit)")
    parser.add_argument("--verify", action="store_true",
                        help="tcp only: replay the run in-process (same controller, config and seed) and compare "
                             "the trajectories, every message, the reports and the measures; exit 3 if they differ")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex run``."""
    physics = replace(physics, max_intervals=args.intervals)
    controller = resolve_controller(args.controller)  # an unknown or broken controller stops here
    faults = check_transport(args.transport, args.inject_fault, args.verify, physics)
    listen = listening(args, faults)
    outputs = {f"--{option}": getattr(args, option) for option in ("json", "messages", "rrd")}
    check_distinct_outputs(outputs)
    for option, path in outputs.items():
        if path is not None:
            ensure_writable(path, option)
    if args.rrd is not None:
        from selfex_marl.telemetry.recorder import check_rerun_enabled  # rerun is slow to import: only when asked

        check_rerun_enabled()
    options = controller.prepare(physics, controller_options(controller, args))  # e.g. SelfEx's pre-experiment
    observers: list[EpisodeObserver] = [IntervalPrinter()]
    with contextlib.ExitStack() as telemetry:  # closes the .rrd file even on an error or Ctrl-C
        if args.rrd:
            from selfex_marl.telemetry import RunRecorder  # rerun is slow to import: only when asked

            observers.append(telemetry.enter_context(
                RunRecorder(args.rrd, physics, controller=args.controller, seed=args.seed, options=options)))
        run = partial(run_controller_tcp, faults=faults, **listen) if args.transport == "tcp" else run_episode
        result = run(args.controller, physics, args.seed, options=options,
                     record_messages=bool(args.messages or args.rrd or args.verify), observers=observers)
    print_summary(args.controller, result)
    if args.json is not None:
        write_result(args.json, result.to_json(), physics, options)
    if args.messages is not None:
        write_messages(args.messages, result)
    if args.rrd:
        print(f"telemetry: {args.rrd} (open it with: rerun {args.rrd})")
    if result.failure or result.metrics.physics_error:
        return 1
    if args.verify:  # the run against its in-process twin
        return print_verification(result, compare_with_twin(result, args.controller, physics, args.seed, options))
    return 0


def listening(args: argparse.Namespace, faults: list) -> dict[str, object]:
    """The pool options of ``--listen`` (none without it): its address, secret and TLS.

    Raises:
        ValueError: ``--listen`` without tcp, without ``--secret-file``, with faults, or its
            options without it; a secret file or certificate that cannot be used.
    """
    given = [f"--{name.replace('_', '-')}" for name in ("secret_file", "cert", "key") if getattr(args, name)]
    if args.listen is None:
        if given:
            raise ValueError(f"{', '.join(given)} need --listen")
        return {}
    if args.transport != "tcp":
        raise ValueError("--listen needs --transport tcp")
    if args.secret_file is None:
        raise ValueError("--listen needs --secret-file FILE (made if absent, then copied to every unit's host)")
    if faults:
        raise ValueError("--inject-fault needs the units spawned by the run: drop --listen")
    if args.secret_file.exists():
        secret = read_secret_file(args.secret_file)
    else:
        secret = create_secret_file(args.secret_file)
        print(f"wrote a new secret to {args.secret_file} (mode 0600): copy it to every unit's host")
    tls = tls_config(args.listen[0], args.cert, args.key)
    return {"listen": Listen(args.listen, secret, tls, unit_timeout=args.unit_timeout), "connect_timeout": args.wait}
