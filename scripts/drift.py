"""The drift report: re-runs the commands behind committed results and prints every figure
that moved, old beside new. ``scripts/lock`` runs it after re-resolving; an empty report
means the new versions reproduce what the docs quote.

    python scripts/drift.py            # the quick results (demo, baselines, calibration defaults): ~2 min
    python scripts/drift.py --full     # also reproduce, search, walls, the fixed mix: ~45 min on 2 cores
    python scripts/drift.py --write    # then copy the new outputs over the committed ones

A figure moves when it differs by more than ``--tolerance`` (relative, default 2%): the
same versions on another CPU give other last bits, which chaotic runs carry into the third
significant digit (two CPUs with the lock: up to 0.7%), while another MuJoCo version moves
figures by tens of percent (4.1.0 to 4.2.0: Type4's avgΔS 0.254 to 0.120). Run times,
counts of reused runs and provenance are not figures.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TOLERANCE = 0.02
NOT_FIGURES = {"provenance", "wall_seconds", "runs_reused", "runs_computed", "storage", "errors"}


@dataclass(frozen=True)
class Result:
    """A committed file, the ``selfex`` command that wrote it, and where it writes it under ``{tmp}``."""

    committed: str
    command: tuple[str, ...]
    written: str
    full: bool = False


RESULTS = (
    Result("docs/demo/results.json", ("demo", "--out", "{tmp}/demo"), "demo/results.json"),
    Result("docs/results/calibration/baselines.json",
           ("baselines", "--intervals", "50", "--json", "{tmp}/baselines.json"), "baselines.json"),
    Result("docs/results/calibration/defaults.json",
           ("calibrate", "--evaluate", "--intervals", "50", "--conditions", "3", "--json", "{tmp}/defaults.json"),
           "defaults.json"),
    Result("docs/results/reproduce/summary.json",
           ("reproduce", "--out", "{tmp}/reproduce", "--runs", "20", "--best", "docs/results/search/best.json",
            "--fixed-mix", "docs/results/upper_bound.json", "--fixed-mix-evaluations", "0", "--workers", "2"),
           "reproduce/summary.json", full=True),
    Result("docs/results/verdict.json",
           ("reproduce", "--out", "{tmp}/reproduce", "--runs", "20", "--best", "docs/results/search/best.json",
            "--fixed-mix", "docs/results/upper_bound.json", "--fixed-mix-evaluations", "0", "--workers", "2"),
           "reproduce/verdict.json", full=True),
    Result("docs/results/fixed_mix/fixed_mix.json",
           ("fixed-mix", "--out", "{tmp}/fixed-mix", "--starts", "100-102", "--intervals", "20", "--evaluations", "300",
            "--workers", "2"),
           "fixed-mix/fixed_mix.json", full=True),
    Result("docs/results/search/best.json",
           ("search", "--objective", "constrained", "--trials", "1000", "--intervals", "10", "--finalists", "20",
            "--workers", "2", "--out", "{tmp}/search"),
           "search/best.json", full=True),
    Result("docs/results/search-pareto/best.json",
           ("search", "--trials", "200", "--seeds", "0,1,2", "--holdout-seeds", "10-19", "--intervals", "50",
            "--workers", "2", "--out", "{tmp}/search-pareto", "--upper-bound",
            "docs/results/upper_bound.json"),
           "search-pareto/best.json", full=True),
    Result("docs/results/walls/walls.json",
           ("walls", "--best", "docs/results/search/best.json", "--seeds", "10-29", "--workers", "2", "--out",
            "{tmp}/walls"),
           "walls/walls.json", full=True),
)


def figures(data: object, where: str = "") -> dict[str, float]:
    """Every number in ``data`` by its path, leaving out :data:`NOT_FIGURES`."""
    if isinstance(data, dict):
        return {k: v for key, value in data.items() if key not in NOT_FIGURES
                for k, v in figures(value, f"{where}.{key}").items()}
    if isinstance(data, list):
        return {k: v for index, value in enumerate(data) for k, v in figures(value, f"{where}[{index}]").items()}
    if isinstance(data, (int, float)) and not isinstance(data, bool):
        return {where: float(data)}
    return {}


def moved(old: dict[str, float], new: dict[str, float], tolerance: float) -> tuple[list[str], float]:
    """One line per figure in both that differs beyond ``tolerance`` (a field only one has,
    such as a new config field, is not a figure that moved); and the largest relative change."""
    lines, largest = [], 0.0
    for key in sorted(old.keys() | new.keys()):
        a, b = old.get(key), new.get(key)
        if a is None or b is None:  # a field added or dropped (e.g. a new config field): no figure moved
            continue
        change = abs(b - a) / max(abs(a), 1e-12)
        largest = max(largest, change if abs(b - a) > 1e-12 else 0.0)
        if not math.isclose(a, b, rel_tol=tolerance, abs_tol=1e-9):
            lines.append(f"  {key}: {a:.6g} -> {b:.6g} ({(b - a) / abs(a):+.1%})" if a else f"  {key}: 0 -> {b:.6g}")
    return lines, largest


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="also the long experiments")
    parser.add_argument("--write", action="store_true", help="copy the new outputs over the committed files")
    parser.add_argument("--tolerance", type=float, default=TOLERANCE, help="relative change that counts as moved")
    args = parser.parse_args()
    selfex = Path(sys.executable).parent / "selfex"
    chosen = [r for r in RESULTS if args.full or not r.full]
    total_moved = 0
    with tempfile.TemporaryDirectory() as tmp:
        done: set[tuple[str, ...]] = set()
        for result in chosen:
            command = tuple(part.format(tmp=tmp) for part in result.command)
            if command not in done:
                print(f"$ selfex {' '.join(result.command)}", flush=True)
                run = subprocess.run([str(selfex), *command], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True, cwd=ROOT)
                if run.returncode:
                    print(run.stderr[-4000:], file=sys.stderr)
                    raise SystemExit(f"selfex {' '.join(command)} failed (exit {run.returncode})")
                done.add(command)
            new_path, old_path = Path(tmp) / result.written, ROOT / result.committed
            lines, largest = moved(figures(json.loads(old_path.read_text())), figures(json.loads(new_path.read_text())),
                                   args.tolerance)
            total_moved += len(lines)
            print(f"{result.committed}: {f'{len(lines)} figures moved' if lines else 'within tolerance'} "
                  f"(largest change {largest:.2%})")
            print("\n".join(lines[:40] + ([f"  ... {len(lines) - 40} more"] if len(lines) > 40 else [])))
            if args.write:
                for sibling in new_path.parent.iterdir():
                    if sibling.is_file() and (old_path.parent / sibling.name).exists():
                        shutil.copy(sibling, old_path.parent / sibling.name)
                shutil.copy(new_path, old_path)
    print(f"drift report: {total_moved} figures moved in {len(chosen)} committed results"
          if total_moved else f"drift report: empty, {len(chosen)} committed results reproduced within {args.tolerance:.0%}")
    return 1 if total_moved else 0


if __name__ == "__main__":
    sys.exit(main())
