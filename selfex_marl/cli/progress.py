"""A progress bar on stderr, advanced once per interval of every run it watches."""

from __future__ import annotations

import sys

from tqdm import tqdm

from selfex_marl.runtime import EpisodeObserver


def progress_bar(total: int, description: str) -> tqdm:
    """A tqdm bar of ``total`` intervals on stderr (stdout keeps only the results)."""
    return tqdm(total=total, desc=description, unit="interval", file=sys.stderr, dynamic_ncols=True)


class IntervalProgress(EpisodeObserver):
    """Advances ``bar`` by one per finished interval."""

    def __init__(self, bar: tqdm) -> None:
        self.bar = bar

    def on_interval(self, interval, reports, metrics) -> None:
        self.bar.update(1)
