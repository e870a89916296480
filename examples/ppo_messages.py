"""PPO with and without the environment's message channel, on one budget: what talking is worth
to a gradient learner, beside the CMA-ES ``learned`` controller.

Trains stable-baselines3's PPO with parameter sharing (the set-up of
``examples/ppo_parameter_sharing.py``) with ``reward="planar"`` and every cube held to the
cheapest pattern's energy (``--energy-budget``, 1 per cube and interval, by construction:
:class:`~selfex_marl.envs.energy_budget.EnergyBudget`), once per message width
(``--widths``; 0: silent, W: W floats to each neighbour through the environment's
channel) and training seed (``--seeds``), every training on the same number of
agent-steps, from jittered starts (``reset_noise_scale`` 1, PPO seeds 1000 + seed). Then
every policy (deterministic actions), the ``learned`` controller (``--learned``, its
policy files, one per training seed), the five patterns and SelfEx run from the same test starts (seeds 0 to
``--starts`` - 1, each its own jittered start) for ``--intervals`` intervals, and it
reports EnC_tot, avgΔS and net travel with 95 % percentile-bootstrap intervals: a width's
over its training seeds and the starts resampled apart; the difference of two widths,
and of each width to another controller, with the starts paired
(:mod:`selfex_marl.experiments.common.statistics`).

Resumable: each training writes ``OUT/width{W}-seed{S}.json`` (its curve and its runs) as
it ends, and a rerun with the same budget, starts and horizon skips the ones there (other
``--widths`` or ``--seeds`` add trainings); the comparators' runs go to
``OUT/comparators.json``, kept while the starts, horizon and ``--learned`` stay; the
tables to ``OUT/summary.json`` and ``OUT/summary.md``, the learning curves to
``OUT/curves.png``.

    python examples/ppo_messages.py --out docs/results/marl/ppo-messages --timesteps 150000 \\
        --widths 0 4 --seeds 0 1 2 --starts 20 --learned docs/results/learned/policy.npz
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ppo_parameter_sharing import evaluate_controller, evaluate_policy, ppo_actor, train  # noqa: E402

from selfex_marl.config import CreatureConfig  # noqa: E402
from selfex_marl.energy import check_budget  # noqa: E402
from selfex_marl.experiments.common.statistics import (  # noqa: E402
    crossed_difference_interval,
    crossed_interval,
)
from selfex_marl.patterns import PATTERN_NAMES  # noqa: E402
from selfex_marl.provenance import set_command  # noqa: E402
from selfex_marl.runtime.io import write_result, write_text  # noqa: E402
from selfex_marl.runtime.pre_experiment import run_pre_experiment  # noqa: E402
from selfex_marl.runtime.runner import run_episode  # noqa: E402

MEASURES = ("energy", "avg_delta_s", "net_travel")
LIBRARIES = ("torch", "stable_baselines3", "supersuit", "gymnasium", "pettingzoo")
TRAINING_SEED = 1000
"""PPO's seed is this plus the training seed: no training start is a test start."""


def libraries() -> dict[str, str]:
    """The versions of the learning stack (the numeric ones are in every provenance)."""
    return {name: importlib.metadata.version(name) for name in LIBRARIES}


def physics(width: int, intervals: int) -> CreatureConfig:
    """The creature of every run: planar reward, jittered starts, the channel ``width`` floats wide."""
    return CreatureConfig(reward="planar", message_width=width, reset_noise_scale=1.0, max_intervals=intervals)


def one_training(width: int, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """Trains one policy and runs it from every test start."""
    model, curve, rate = train(physics(width, args.train_intervals), args.timesteps, TRAINING_SEED + seed,
                               energy_budget=args.energy_budget)
    actor, evaluation = ppo_actor(model), physics(width, args.intervals)
    runs = [evaluate_policy(actor, evaluation, seed=start, energy_budget=args.energy_budget, rewards=("planar",))
            for start in range(args.starts)]
    return {"width": width, "seed": seed, "ppo_seed": TRAINING_SEED + seed, "agent_steps": int(model.num_timesteps),
            "agent_steps_per_second": rate, "seconds": curve.points[-1]["seconds"] if curve.points else None,
            "curve": curve.points, "runs": runs}


def comparators(args: argparse.Namespace) -> dict[str, list[list[dict[str, Any]]]]:
    """The patterns, SelfEx and the learned policies from the same test starts, each a list of its
    policies' runs (one for a pattern or SelfEx; the runner's controllers talk on its bus, so the
    environment's channel is off for them)."""
    config = physics(0, args.intervals)
    starts = range(args.starts)
    out = {name: [[evaluate_controller(name, config, start) for start in starts]] for name in PATTERN_NAMES}
    repertoires = run_pre_experiment(config).repertoires
    out["SelfEx"] = [[evaluate_controller("selfex", config, start, repertoires) for start in starts]]
    if args.learned:
        out["learned (CMA-ES)"] = [[_learned_run(config, start, path) for start in starts] for path in args.learned]
    return out


def _learned_run(config: CreatureConfig, start: int, policy: Path) -> dict[str, Any]:
    result = run_episode("learned", config, start, options={"policy": str(policy)})
    return {**result.metrics.summary(), "net_travel": result.net_travel, "intervals": result.metrics.intervals}


def _table(runs_per_policy: list[list[dict[str, Any]]], measure: str) -> np.ndarray:
    return np.array([[run[measure] for run in runs] for runs in runs_per_policy], dtype=float)


def summarise(trainings: dict[str, dict[str, Any]], others: dict[str, list[list[dict[str, Any]]]],
              widths: list[int]) -> dict[str, Any]:
    """Each width's measures over its seeds and starts, each comparator's, and the paired differences."""
    groups = {f"PPO, width {w}": [t["runs"] for t in trainings.values() if t["width"] == w] for w in widths}
    groups.update(others)
    rows = {name: {m: crossed_interval(_table(g, m)).as_dict() for m in MEASURES} | {"policies": len(g)}
            for name, g in groups.items()}
    for w in widths:
        per_seed = [t for t in trainings.values() if t["width"] == w]
        rows[f"PPO, width {w}"]["seed_means"] = {
            m: [float(np.mean([run[m] for run in t["runs"]])) for t in per_seed] for m in MEASURES}
    differences = {}
    for i, w in enumerate(widths):  # each width against the narrower ones given before it, then every comparator
        name = f"PPO, width {w}"
        for other in [f"PPO, width {v}" for v in widths[:i]] + list(others):
            differences[f"{name} − {other}"] = {
                m: crossed_difference_interval(_table(groups[name], m), _table(groups[other], m)).as_dict()
                for m in MEASURES}
    return {"rows": rows, "differences": differences}


def _number(value: float, digits: int) -> str:
    return f"{round(value, digits) + 0.0:.{digits}f}"  # + 0.0: no "-0.00"


def _cell(interval: dict[str, float], digits: int) -> str:
    return (f"{_number(interval['mean'], digits)} [{_number(interval['low'], digits)}, "
            f"{_number(interval['high'], digits)}]")


def markdown(summary: dict[str, Any], settings: dict[str, Any]) -> str:
    """The two tables of ``summary`` as Markdown."""
    lines = [f"Every controller from the same {settings['starts']} test starts (seeds 0-{settings['starts'] - 1}, "
             f"jittered), {settings['intervals']} intervals; 95 % bootstrap intervals (a PPO width: its "
             f"{len(settings['seeds'])} training seeds and the starts resampled apart).", "",
             "| controller | training seeds | EnC_tot | avgΔS | net travel (edges per interval) |",
             "|---|---:|---:|---:|---:|"]
    for name, row in summary["rows"].items():
        seeds = row["policies"] if name.startswith(("PPO", "learned")) else "—"
        lines.append(f"| {name} | {seeds} | {_cell(row['energy'], 2)} | {_cell(row['avg_delta_s'], 3)} | "
                     f"{_cell(row['net_travel'], 3)} |")
    lines += ["", "Paired differences (the same starts):", "",
              "| difference | EnC_tot | avgΔS | net travel |", "|---|---:|---:|---:|"]
    for name, row in summary["differences"].items():
        lines.append(f"| {name} | {_cell(row['energy'], 2)} | {_cell(row['avg_delta_s'], 3)} | "
                     f"{_cell(row['net_travel'], 3)} |")
    return "\n".join(lines) + "\n"


def plot(trainings: dict[str, dict[str, Any]], widths: list[int], path: Path) -> None:
    """Each training's learning curve, coloured by width."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    colours = dict(zip(widths, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for label, training in sorted(trainings.items()):
        points = training["curve"]
        first = training["seed"] == min(t["seed"] for t in trainings.values() if t["width"] == training["width"])
        ax.plot([p["timesteps"] for p in points], [p["mean_return"] for p in points], color=colours[training["width"]],
                alpha=0.8, label=f"message width {training['width']}" if first else None)
    ax.set_xlabel("agent-steps (one cube, one clock phase)")
    ax.set_ylabel("mean episode return of one agent")
    ax.set_title("PPO on the 10-cube creature, planar reward, 1 energy per cube and interval")
    ax.legend(loc="lower right")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (resumed from)")
    parser.add_argument("--timesteps", type=int, default=150_000, help="agent-steps per training (default 150000)")
    parser.add_argument("--widths", type=int, nargs="+", default=[0, 4], help="message widths (default 0 4)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)")
    parser.add_argument("--starts", type=int, default=20, help="test starts, seeds 0.. (default 20)")
    parser.add_argument("--intervals", type=int, default=50, help="test episode length (default 50)")
    parser.add_argument("--train-intervals", type=int, default=25, help="training episode length (default 25)")
    parser.add_argument("--energy-budget", type=float, default=1.0,
                        help="energy per cube and interval (default 1: the cheapest pattern's)")
    parser.add_argument("--learned", type=Path, nargs="+", default=[],
                        help="the learned controller's policy files to compare (one per training seed)")
    args = parser.parse_args(argv)
    try:
        args.energy_budget = check_budget(args.energy_budget)
        for width in args.widths:
            physics(width, args.intervals)  # a bad width: a ConfigError naming it
        if args.timesteps < 1 or args.starts < 2 or args.intervals < 1 or args.train_intervals < 1:
            raise ValueError("--timesteps, --intervals and --train-intervals must be >= 1 and --starts >= 2")
        if len(set(args.widths)) != len(args.widths) or len(set(args.seeds)) != len(args.seeds):
            raise ValueError("--widths and --seeds must be distinct")
        for policy in args.learned:
            if not policy.is_file():
                raise ValueError(f"--learned {policy}: no such policy file")
    except ValueError as exc:
        parser.error(str(exc))
    set_command(["python examples/ppo_messages.py", *(sys.argv[1:] if argv is None else argv)])
    args.out.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in vars(args).items() if k != "out"}
    settings["learned"] = [str(policy) for policy in args.learned]
    trained_on = {k: settings[k] for k in ("timesteps", "starts", "intervals", "train_intervals", "energy_budget")}
    compared_on = {k: settings[k] for k in ("starts", "intervals", "learned")}
    base = physics(0, args.intervals)
    trainings = {}
    for width in args.widths:
        for seed in args.seeds:
            path = args.out / f"width{width}-seed{seed}.json"
            if path.exists():
                stored = json.loads(path.read_text())
                if stored.get("settings") != trained_on:
                    parser.error(f"{path} was made with other settings ({stored.get('settings')}); "
                                 "use another --out")
                trainings[path.stem] = stored["training"]
                continue
            print(f"training width {width}, seed {seed}: {args.timesteps} agent-steps", flush=True)
            training = one_training(width, seed, args)
            write_result(path, {"settings": trained_on, "libraries": libraries(), "training": training},
                         physics(width, args.intervals))
            trainings[path.stem] = training
            means = {m: np.mean([r[m] for r in training["runs"]]) for m in MEASURES}
            print(f"  {training['agent_steps_per_second']:.0f} agent-steps/s; EnC_tot {means['energy']:.2f}, "
                  f"avgΔS {means['avg_delta_s']:.3f}, net travel {means['net_travel']:.3f}", flush=True)
    stored_path = args.out / "comparators.json"
    stored = json.loads(stored_path.read_text()) if stored_path.exists() else None
    if stored is not None and stored.get("settings") == compared_on:
        others = stored["runs"]
    else:
        print("the comparators from the same starts", flush=True)
        others = comparators(args)
        write_result(stored_path, {"settings": compared_on, "runs": others}, base)
    summary = summarise(trainings, others, args.widths)
    write_result(args.out / "summary.json", {"settings": settings, "libraries": libraries(),
                                             "physics": asdict(base), **summary}, base)
    write_text(args.out / "summary.md", markdown(summary, settings))
    plot(trainings, args.widths, args.out / "curves.png")
    print(markdown(summary, settings))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
