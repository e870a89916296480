"""``selfex run``: one episode of SelfEx or of a pattern, measured interval by interval."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.io import ensure_writable, write_json
from selfex_marl.experiments.pre_experiment import run_pre_experiment
from selfex_marl.experiments.runner import CONTROLLERS, EpisodeObserver, EpisodeResult, run_episode


class _IntervalPrinter(EpisodeObserver):
    def on_interval(self, interval, reports, metrics) -> None:
        print(f"interval {interval:4d}  EnC_tot {metrics.energy[-1]:6.2f}  avgΔS {metrics.avg_delta_s[-1]:.3f}")


def write_messages(path: str | Path, result: EpisodeResult) -> None:
    """Writes every message of the run as one JSON object per line."""
    with open(path, "w") as handle:
        for message in result.traffic:
            handle.write(json.dumps(message.to_dict(), separators=(",", ":")) + "\n")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``run`` command."""
    parser = subparsers.add_parser("run", help="run one episode of SelfEx or of a pattern")
    parser.add_argument("--controller", choices=CONTROLLERS, default="selfex")
    parser.add_argument("--intervals", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="PATH", help="write the run's summary and per-interval measures")
    parser.add_argument("--messages", metavar="PATH", help="write every message as a JSON line")
    parser.add_argument("--cache-dir", type=Path, help="pre-experiment cache folder")
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, config: CreatureConfig) -> int:
    """Runs ``selfex run``."""
    if args.intervals < 1:
        raise ValueError(f"--intervals must be >= 1, got {args.intervals}")
    for option in ("json", "messages"):
        if getattr(args, option):
            ensure_writable(getattr(args, option), f"--{option}")
    repertoires = None
    if args.controller == "selfex":
        pre = run_pre_experiment(config, SelfExConfig(), cache_dir=args.cache_dir)
        print(f"pre-experiment: {'cached' if pre.from_cache else 'ran now'}, {pre.cache_path}")
        repertoires = pre.repertoires
    result = run_episode(
        args.controller, config, args.seed, intervals=args.intervals, repertoires=repertoires,
        record_messages=bool(args.messages), observers=[_IntervalPrinter()],
    )
    summary = result.metrics.summary()
    print(f"{args.controller}: {result.metrics.intervals} intervals, mean EnC_tot {summary['energy']:.3f}, "
          f"mean avgΔS {summary['avg_delta_s']:.4f}, mutations α {result.mutations['alpha']} β {result.mutations['beta']}")
    if args.json:
        write_json(args.json, result.to_json())
    if args.messages:
        write_messages(args.messages, result)
    for problem in (result.failure, result.metrics.physics_error):
        if problem:
            print(f"run stopped early: {problem}")
    return 1 if result.failure or result.metrics.physics_error else 0
