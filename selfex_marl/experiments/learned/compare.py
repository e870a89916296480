"""The learned controller against SelfEx, the phase oscillator and the patterns, over jittered starts.

The earlier comparison, of one policy per arm: ``docs/results/learned/comparison.json`` was
made by it (its command line names it). ``selfex compare-learned``
(:mod:`~selfex_marl.experiments.learned.comparison`) is the comparison of arms of several
training seeds, resumable, with paired differences.

``python -m selfex_marl.experiments.learned.compare --out DIR`` (the example oscillator
must be importable: ``PYTHONPATH=examples/phase_oscillator``) runs

* at every chain length of ``--lengths`` (the policy trained on 10 cubes, not retrained):
  the learned policy, SelfEx and the phase oscillator;
* at 10 cubes: the same policy with every message zeroed (``"mute"``), the policy trained
  without messages (``--silent``), and Table 1's five patterns;

each over the seeds ``0 .. --seeds - 1`` with jittered starts (``reset_noise_scale``
``--start-noise``), and writes ``DIR/comparison.json`` (every run, and each row's mean
with its 95 % bootstrap interval, :func:`~selfex_marl.experiments.common.statistics.mean_interval`)
and ``DIR/comparison.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.learned.train import measure_run
from selfex_marl.experiments.common.statistics import mean_interval
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.provenance import set_command
from selfex_marl.runtime.executor import make_executor
from selfex_marl.runtime.io import write_result, write_text
from selfex_marl.runtime.registry import resolve_controller

OSCILLATOR = "phase_oscillator:make_agents"
MEASURES = ("energy", "avg_delta_s", "net_travel")


def plan(policy: str, silent: str | None, lengths: list[int]) -> list[tuple[str, int, str, dict[str, Any]]]:
    """Rows as ``(label, n_units, controller, options)``."""
    rows = []
    for n in lengths:
        rows += [("learned", n, "learned", {"policy": policy}), ("SelfEx", n, "selfex", {}),
                 ("phase oscillator", n, OSCILLATOR, {})]
    rows += [("learned, messages zeroed", 10, "learned", {"policy": policy, "mute": True})]
    if silent:
        rows += [("learned without messages (trained so)", 10, "learned", {"policy": silent})]
    rows += [(p, 10, p, {}) for p in PATTERN_NAMES]
    return rows


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in runs if not r["failed"]]
    out: dict[str, Any] = {"runs": len(runs), "failed": len(runs) - len(ok)}
    for m in MEASURES:
        i = mean_interval([r[m] for r in ok])
        out[m] = {"mean": i.mean, "low": i.low, "high": i.high}
    return out


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| controller | cubes | runs | EnC_tot | EnC_tot / cube | avgΔS | net travel |", "|---|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        s = row["summary"]
        cell = lambda m, f: f"{s[m]['mean']:{f}} [{s[m]['low']:{f}}, {s[m]['high']:{f}}]"  # noqa: E731
        lines.append(f"| {row['label']} | {row['n_units']} | {s['runs']} | {cell('energy', '.2f')} | "
                     f"{s['energy']['mean'] / row['n_units']:.2f} | {cell('avg_delta_s', '.3f')} | "
                     f"{cell('net_travel', '.3f')} |")
    return "\n".join(lines) + "\n"


def curve_figure(trainings: dict[str, Path], path: Path) -> None:
    """The training curves (best score per generation, and best so far) of ``training.json`` files, as a PNG."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.4, 3.8))
    for label, file in trainings.items():
        history = json.loads(Path(file).read_text())["history"]
        gens = [row["generation"] for row in history]
        line, = axis.plot(gens, [row["best_so_far"] for row in history], label=f"{label}: best so far")
        axis.plot(gens, [row["mean_score"] for row in history], ls=":", color=line.get_color(),
                  label=f"{label}: generation mean")
    axis.set_xlabel("generation")
    axis.set_ylabel("score (net travel - energy penalty)")
    axis.legend(fontsize=8)
    axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", required=True)
    parser.add_argument("--silent", help="a policy trained without messages (width 0)")
    parser.add_argument("--lengths", default="5,10,20,40")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--intervals", type=int, default=50)
    parser.add_argument("--start-noise", type=float, default=1.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--training", nargs="*", default=[], metavar="LABEL=FILE",
                        help="training.json files whose curves go into DIR/training.png")
    args = parser.parse_args(argv)
    set_command(["python", "-m", "selfex_marl.experiments.learned.compare", *(argv or sys.argv[1:])])
    lengths = [int(n) for n in args.lengths.split(",")]
    base = replace(CreatureConfig(), max_intervals=args.intervals, reset_noise_scale=args.start_noise)
    rows = plan(args.policy, args.silent, lengths)
    prepared = {}
    cached = {c for _, _, c, _ in rows if resolve_controller(c).takes("cache_dir")}  # SelfEx: its pre-experiment
    for label, n, controller, options in rows:  # prepared once per length, here, not in every worker
        if controller in cached and (controller, n) not in prepared:
            prepared[controller, n] = resolve_controller(controller).prepare(replace(base, n_units=n), options)
    start = time.monotonic()
    with make_executor(args.workers) as executor:
        futures = [[executor.submit(measure_run, c, prepared.get((c, n), o),
                                    replace(base, n_units=n), seed) for seed in range(args.seeds)]
                   for label, n, c, o in rows]
        bar = tqdm(total=len(rows) * args.seeds, desc="compare", unit="run", file=sys.stderr)
        results = []
        for (label, n, c, o), row in zip(rows, futures):
            runs = []
            for f in row:
                runs.append(f.result())
                bar.update(1)
            results.append({"label": label, "n_units": n, "controller": c, "options": o, "runs": runs,
                            "summary": summarise(runs)})
        bar.close()
    wall = time.monotonic() - start
    settings = {"seeds": list(range(args.seeds)), "intervals": args.intervals, "start_noise": args.start_noise,
                "lengths": lengths, "workers": args.workers, "wall_s": round(wall, 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    write_result(args.out / "comparison.json", {"settings": settings, "rows": results}, base)
    write_text(args.out / "comparison.md", table(results))
    if args.training:
        curve_figure(dict(item.split("=", 1) for item in args.training), args.out / "training.png")
    print(table(results))
    print(f"wall {wall:.0f} s; wrote {args.out / 'comparison.json'} and comparison.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
