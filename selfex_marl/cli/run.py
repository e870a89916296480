"""``selfex run``: one episode of a controller (SelfEx, a pattern, or your own), measured interval by interval."""

from __future__ import annotations

import argparse
import contextlib
from dataclasses import replace
from pathlib import Path

from selfex_marl.agents.registry import resolve_controller
from selfex_marl.cli.arguments import (
    add_cache_dir,
    add_command,
    check_distinct_outputs,
    json_object,
    non_negative_int,
    path_argument,
    positive_int,
)
from selfex_marl.config import CreatureConfig
from selfex_marl.distributed.faults import check_faults, parse_fault
from selfex_marl.distributed.process_pool import run_controller_tcp, selfex_tcp_config
from selfex_marl.envs.creature_model import unit_name
from selfex_marl.experiments.pre_experiment import load_repertoires, run_pre_experiment
from selfex_marl.runtime import CONTROLLERS, EpisodeObserver, EpisodeResult, run_episode
from selfex_marl.runtime.io import dumps, ensure_writable, open_output, write_result
from selfex_marl.runtime.runner import OPEN_LOOP

TRANSPORTS = ("inprocess", "tcp")


class _IntervalPrinter(EpisodeObserver):
    def on_interval(self, interval, reports, metrics) -> None:
        print(f"interval {interval:4d}  EnC_tot {metrics.energy[-1]:6.2f}  avgΔS {metrics.avg_delta_s[-1]:.3f}")


def write_messages(path: str | Path, result: EpisodeResult) -> None:
    """Writes every message of the run as one strict JSON object per line (:func:`~selfex_marl.runtime.io.open_output`)."""
    with open_output(path) as handle:
        for message in result.traffic:
            handle.write(dumps(message.to_dict(), separators=(",", ":")) + "\n")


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
                  "selfex run --transport tcp --inject-fault kill:unit_4@3"],
    )
    parser.add_argument("--controller", metavar="NAME", default="selfex",
                        help=f"a built-in ({', '.join(c for c in CONTROLLERS if c != OPEN_LOOP)}: one SelfEx "
                             "lymphnode per unit, or a pattern of Table 1), an installed entry point in the group "
                             "selfex_marl.controllers, or package.module:factory (see docs/controllers.md)")
    parser.add_argument("--controller-config", metavar="JSON", type=json_object, default={},
                        help="the controller's options, a JSON object (what its factory gets as config)")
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
                             "wrote, maybe on another machine) instead of the pre-experiment")
    parser.add_argument("--transport", choices=TRANSPORTS, default="inprocess",
                        help="inprocess: one asyncio task per agent; tcp: one OS process per unit "
                             "(same result, see docs/distributed.md)")
    parser.add_argument("--inject-fault", metavar="KIND:AGENT@INTERVAL", action="append", default=[],
                        help="tcp only, repeatable: e.g. kill:unit_4@3 kills unit_4's process at the start of "
                             "interval 3; the unit turns passive and the run goes on")
    parser.set_defaults(handler=main)


def _check_transport(args: argparse.Namespace, config: CreatureConfig) -> list:
    """Returns the faults to inject, refusing what the transport cannot do."""
    if args.inject_fault and args.transport != "tcp":
        raise ValueError("--inject-fault needs --transport tcp (in-process agents share one process)")
    agents = [unit_name(i) for i in range(config.n_units)]
    return list(check_faults([parse_fault(text) for text in args.inject_fault], agents, config.max_intervals))


def _run(args: argparse.Namespace, config: CreatureConfig, repertoire_path, faults, **kwargs) -> EpisodeResult:
    """Runs the episode in-process, or with one process per unit (``--transport tcp``)."""
    if args.transport == "tcp":
        kwargs.pop("repertoires")
        options = kwargs.pop("options")
        selfex_config = kwargs.pop("selfex_config")
        if args.controller == "selfex":
            options = {**options, **selfex_tcp_config(repertoire_path, selfex_config)}
        return run_controller_tcp(args.controller, config, args.seed, options, faults=faults, **kwargs)
    return run_episode(args.controller, config, args.seed, **kwargs)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex run``."""
    config = replace(config, max_intervals=args.intervals)
    resolve_controller(args.controller)  # an unknown or broken controller stops here, before anything runs
    faults = _check_transport(args, config)
    outputs = {f"--{option}": getattr(args, option) for option in ("json", "messages", "rrd")}
    check_distinct_outputs(outputs)
    for option, path in outputs.items():
        if path is not None:
            ensure_writable(path, option)
    if args.rrd is not None:
        from selfex_marl.telemetry.recorder import (
            check_rerun_enabled,  # rerun is slow to import: only when asked
        )

        check_rerun_enabled()
    repertoires = repertoire_path = None
    if args.repertoires is not None and args.controller != "selfex":
        raise ValueError(f"--repertoires goes with controller 'selfex', not {args.controller!r}")
    if args.repertoires is not None:
        pre = load_repertoires(args.repertoires, config, args.selfex_config)
        print(f"repertoires: {pre.cache_path}")
        repertoires, repertoire_path = pre.repertoires, pre.cache_path
    elif args.controller == "selfex":
        pre = run_pre_experiment(config, args.selfex_config, cache_dir=args.cache_dir)
        print(f"pre-experiment: {'cached' if pre.from_cache else 'ran now'}, {pre.cache_path}")
        repertoires, repertoire_path = pre.repertoires, pre.cache_path
    observers: list[EpisodeObserver] = [_IntervalPrinter()]
    with contextlib.ExitStack() as telemetry:  # closes the .rrd file even on an error or Ctrl-C
        if args.rrd:
            from selfex_marl.telemetry import (
                RunRecorder,  # rerun is slow to import: only when asked
            )

            observers.append(telemetry.enter_context(RunRecorder(
                args.rrd, config, controller=args.controller, seed=args.seed,
                selfex_config=args.selfex_config if args.controller == "selfex" else None,
            )))
        result = _run(
            args, config, repertoire_path, faults, repertoires=repertoires, options=args.controller_config,
            selfex_config=args.selfex_config if args.controller == "selfex" else None,
            record_messages=bool(args.messages or args.rrd), observers=observers,
        )
    summary = result.metrics.summary()
    print(f"{args.controller}: {result.metrics.intervals} intervals, mean EnC_tot {summary['energy']:.3f}, "
          f"mean avgΔS {summary['avg_delta_s']:.4f}, mutations α {result.mutations['alpha']} β {result.mutations['beta']}")
    for event in result.faults:
        print("fault: " + ", ".join(f"{key} {value}" for key, value in event.items()))
    if args.json is not None:
        write_result(args.json, result.to_json(), config, args.selfex_config, args.controller_config)
    if args.messages is not None:
        write_messages(args.messages, result)
    if args.rrd:
        print(f"telemetry: {args.rrd} (open it with: rerun {args.rrd})")
    for problem in (result.failure, result.metrics.physics_error):
        if problem:
            print(f"run stopped early: {problem}")
    return 1 if result.failure or result.metrics.physics_error else 0
