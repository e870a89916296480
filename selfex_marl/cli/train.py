"""``selfex train``: the command line of :mod:`selfex_marl.experiments.learned.train`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from selfex_marl.cli.arguments import add_command, add_executor_arguments, executor_from, positive_int
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.learned import train as learned
from selfex_marl.processes import describe, exit_status
from selfex_marl.runtime.io import write_result

METHODS = ("cma",)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Registers the ``train`` command."""
    parser = add_command(
        subparsers, "train",
        description=learned.__doc__,
        examples=["selfex train --method cma --out out/learned --generations 40 --workers 2",
                  "selfex train --method cma --out out/learned-silent --width 0 --generations 40 --workers 2"],
    )
    parser.add_argument("--method", choices=METHODS, default="cma", help="how the shared weights are searched")
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder: policy.npz, training.json, checkpoint.npz (resumed from)")
    parser.add_argument("--generations", type=positive_int, default=40, help="CMA-ES generations in all")
    parser.add_argument("--popsize", type=positive_int, default=10, help="candidates per generation")
    parser.add_argument("--episodes", type=positive_int, default=2, help="episodes per candidate (jittered starts)")
    parser.add_argument("--intervals", type=positive_int, default=20, help="intervals per episode")
    parser.add_argument("--hidden", type=positive_int, default=4, help="hidden tanh units of the network")
    parser.add_argument("--width", type=int, default=4, help="floats per message (0: a policy that never talks)")
    parser.add_argument("--sigma", type=float, default=0.15, help="CMA-ES's initial step size")
    parser.add_argument("--start-noise", type=float, default=1.0, help="the starts' jitter (reset_noise_scale)")
    parser.add_argument("--objective", choices=learned.OBJECTIVES, default="net_travel",
                        help="what the score rewards, energy held to the cheapest pattern's by a penalty")
    parser.add_argument("--seed", type=int, default=0, help="seeds the initial weights and CMA-ES")
    add_executor_arguments(parser)
    parser.set_defaults(handler=main)


def main(args: argparse.Namespace, physics: CreatureConfig) -> int:
    """Runs ``selfex train``."""
    settings = learned.TrainSettings(
        hidden=args.hidden, width=args.width, popsize=args.popsize, episodes=args.episodes,
        intervals=args.intervals, sigma=args.sigma, seed=args.seed, start_noise=args.start_noise,
        objective=args.objective)
    with executor_from(args) as executor:
        print(f"train (cma): {args.generations} generations x {args.popsize} candidates x {args.episodes} "
              f"episodes of {args.intervals} intervals, {physics.n_units} cubes, on {executor.describe()}")
        try:
            record = learned.train(physics, settings, args.generations, executor, args.out)
        except KeyboardInterrupt as interrupt:
            print(f"{describe(interrupt)}: the finished generations are in {args.out / learned.CHECKPOINT}; "
                  "the same command resumes", file=sys.stderr)
            return exit_status(interrupt)
    write_result(args.out / "training.json", record, physics, settings)
    best = record["best"]
    runs = best["runs"]
    print(f"best (generation {best['generation']}): score {best['score']:.4f}; on its training episodes "
          f"EnC_tot {sum(r['energy'] for r in runs) / len(runs):.2f}, "
          f"net travel {sum(r['net_travel'] for r in runs) / len(runs):.4f}")
    print(f"wrote {args.out / 'policy.npz'} and {args.out / 'training.json'}")
    print(json.dumps({"use": f"selfex run --controller learned --controller-config "
                             f"'{{\"policy\": \"{args.out / 'policy.npz'}\"}}'"}))
    return 0
