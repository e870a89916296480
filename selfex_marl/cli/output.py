"""What the commands print and write beside their results: interval lines, a run's summary, its messages,
its verification."""

from __future__ import annotations

import sys
from pathlib import Path

from selfex_marl.distributed.twin import DIFFERS
from selfex_marl.runtime import EpisodeObserver, EpisodeResult
from selfex_marl.runtime.io import dumps, open_output


class IntervalPrinter(EpisodeObserver):
    """Prints EnC_tot and avgΔS at the end of every interval."""

    def on_interval(self, interval, reports, metrics) -> None:
        print(f"interval {interval:4d}  EnC_tot {metrics.energy[-1]:6.2f}  avgΔS {metrics.avg_delta_s[-1]:.3f}")


def print_summary(controller: str, result: EpisodeResult) -> None:
    """Prints a run's means, net travel, mutations, faults, and why it stopped early if it did."""
    summary = result.metrics.summary()
    print(f"{controller}: {result.metrics.intervals} intervals, mean EnC_tot {summary['energy']:.3f}, "
          f"mean avgΔS {summary['avg_delta_s']:.4f}, net travel {result.net_travel:.4f} edges per interval, "
          f"mutations α {result.mutations['alpha']} β {result.mutations['beta']}")
    for event in result.faults:
        print("fault: " + ", ".join(f"{key} {value}" for key, value in event.items()))
    for problem in (result.failure, result.metrics.physics_error):
        if problem:
            print(f"run stopped early: {problem}")


def print_verification(result: EpisodeResult, differs: str | None) -> int:
    """``run --verify``: says whether the tcp run and its in-process twin agree; the exit status (0 or 3)."""
    if differs is not None:
        print(f"selfex run: --verify: the tcp run differs from its in-process twin (same controller, config and "
              f"seed), tcp vs in-process: {differs}", file=sys.stderr)
        return DIFFERS
    print(f"verify: the in-process twin agrees bit for bit: {result.metrics.intervals} intervals, "
          f"{len(result.traffic)} messages, the trajectories, interval reports and measures")
    return 0


def write_messages(path: str | Path, result: EpisodeResult) -> None:
    """Writes every message of the run as one strict JSON object per line (:func:`~selfex_marl.runtime.io.open_output`)."""
    with open_output(path) as handle:
        for message in result.traffic:
            handle.write(dumps(message.to_dict(), separators=(",", ":")) + "\n")
