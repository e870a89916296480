"""Compares the example oscillator with SelfEx on the same creature, seeds and measures.

    python examples/phase_oscillator/compare.py --seeds 5 --intervals 50 --out examples/phase_oscillator/comparison.json

Runs SelfEx, the oscillator, and the oscillator without coupling (``coupling`` 0: each
cube on its own) through :func:`selfex_marl.runtime.run_episode`, in-process, on the
default 10-unit creature; writes every run's summary and the means to ``--out`` and
prints them as a Markdown table (docs/controllers.md quotes it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import asdict, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # the example, importable without installing it

from selfex_marl.config import CreatureConfig  # noqa: E402
from selfex_marl.runtime import run_episode  # noqa: E402

ROWS = (("SelfEx", "selfex", {}), ("oscillator", "phase_oscillator:make_agents", {}),
        ("oscillator, coupling 0", "phase_oscillator:make_agents", {"coupling": 0.0}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--intervals", type=int, default=50)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    physics = replace(CreatureConfig(), max_intervals=args.intervals)
    rows = []
    for label, controller, options in ROWS:
        runs = []
        for seed in range(args.seeds):
            result = run_episode(controller, physics, seed, options=options)  # SelfEx: its cached pre-experiment
            summary = result.metrics.summary()
            runs.append({"seed": seed, "energy": summary["energy"], "avg_delta_s": summary["avg_delta_s"],
                         "failure": result.failure})
        energy, delta = [r["energy"] for r in runs], [r["avg_delta_s"] for r in runs]
        rows.append({"label": label, "controller": controller, "config": options, "runs": runs,
                     "energy_mean": statistics.fmean(energy), "energy_std": statistics.stdev(energy),
                     "avg_delta_s_mean": statistics.fmean(delta), "avg_delta_s_std": statistics.stdev(delta)})
    args.out.write_text(json.dumps({"physics": asdict(physics), "seeds": args.seeds, "rows": rows}, indent=1) + "\n")
    print("| controller | runs | EnC_tot | avgΔS |\n|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['label']} | {len(r['runs'])} | {r['energy_mean']:.2f} ± {r['energy_std']:.2f} "
              f"| {r['avg_delta_s_mean']:.3f} ± {r['avg_delta_s_std']:.3f} |")


if __name__ == "__main__":
    main()
