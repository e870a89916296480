"""The figures the docs quote from the search, the upper bound and the walls match docs/results/."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"


def _read(name: str) -> str:
    return (ROOT / name).read_text()


def _json(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def quoted() -> dict[str, list[str]]:
    """Each doc -> the strings it must contain, formatted from the result files."""
    best = _json("search/best.json")
    search, holdout, target = best["search"], best["holdout"], best["target"]
    default = search["default"]["holdout"]
    bound = _json("upper_bound.json")["best"]
    verdict = [
        f"{search['trials']} trials",
        f"{holdout['energy_mean']:.2f}", f"{holdout['avg_delta_s_mean']:.3f}",
        f"{bound['avg_delta_s']:.3f}",
    ]
    return {
        "docs/selfex.md": [*verdict, f"{default['energy_mean']:.2f}", f"{default['avg_delta_s_mean']:.3f}",
                           f"{target['best_pattern_avg_delta_s']:.3f}", f"{target['energy_limit']:.2f}",
                           *walls_rows()],
        "README.md": verdict,
        "docs/reproduction.md": [f"{bound['avg_delta_s']:.3f}", f"{holdout['avg_delta_s_mean']:.3f}",
                                 *reproduce_rows()],
    }


def walls_rows() -> list[str]:
    """docs/selfex.md's walls table: SelfEx's rows in both arenas, from walls/ (40 edges) and walls24/."""
    rows = []
    for arena, folder in (("40", "walls"), ("24", "walls24")):
        means = _json(f"{folder}/walls.json")["means"]
        for label in ("SelfEx default", "SelfEx best"):
            m = means[label]
            rows.append(f"| {arena} | {label} | {m['visits']:.1f} | {m['escapes']:.1f} | {100 * m['escape_rate']:.0f} % "
                        f"| {m['stuck_intervals']:.1f} | {m['at_wall_intervals']:.1f} |")
    return rows


def reproduce_rows() -> list[str]:
    """Table 2's rows of the committed reproduce, as docs/results/reproduce/table2.md writes them."""
    lines = (RESULTS / "reproduce" / "table2.md").read_text().splitlines()
    start = lines.index("## Patterns and SelfEx")
    rows = [line for line in lines[start:] if line.startswith("| Type") or line.startswith("| SelfEx |")
            or line.startswith("| best fixed mix")]
    return rows[:7]


@pytest.mark.parametrize("doc", ["docs/selfex.md", "README.md", "docs/reproduction.md"])
def test_docs_quote_the_committed_results(doc: str) -> None:
    text = _read(doc)
    missing = [figure for figure in quoted()[doc] if figure not in text]
    assert not missing, f"{doc} does not quote {missing} from docs/results/"


def test_the_committed_results_are_complete() -> None:
    for name in ("search/pareto.csv", "search/front.png", "search/best.json", "upper_bound.json",
                 "reproduce/table2.md", "reproduce/table2.csv", "reproduce/obstacles.md", "reproduce/summary.json",
                 "walls/walls.json", "walls/walls.png", "walls24/walls.json", "walls24/walls.png"):
        assert (RESULTS / name).is_file(), name
    best = _json("search/best.json")
    assert set(best) >= {"selfex", "train", "holdout", "headline"}
