"""The figures the docs quote from the search, the upper bound and the walls match docs/results/."""

from __future__ import annotations

import csv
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
                           *walls_rows(), *verdict_rows(), *headline_figures(), *ensemble_figures(), *ensemble_rows()],
        "README.md": [*verdict, *headline_figures()],
        "docs/reproduction.md": [f"{bound['avg_delta_s']:.3f}", f"{holdout['avg_delta_s_mean']:.3f}",
                                 *reproduce_rows(), *headline_figures(), *ensemble_figures()[:3]],
    }


def interval(values: dict, digits: int, signed: bool = False) -> str:
    """``mean [low, high]`` as the docs write an interval."""
    sign = "+" if signed else ""
    return f"{values['mean']:{sign}.{digits}f} [{values['low']:{sign}.{digits}f}, {values['high']:{sign}.{digits}f}]"


def table2(label: str) -> dict:
    """A row of the committed reproduce's table2.csv, its mean and interval per measure."""
    rows = {row["label"]: row for row in csv.DictReader((RESULTS / "reproduce" / "table2.csv").open())}
    return {measure: {part: float(rows[label][f"{measure}_{part}"]) for part in ("mean", "low", "high")}
            for measure in ("energy", "avg_delta_s", "net_travel")}


def headline_figures() -> list[str]:
    """The headline's figures the docs quote: each SelfEx row's and Type2's avgΔS and EnC_tot with
    their intervals (table2.csv), SelfEx's gap to the farthest pattern and its energy margin (verdict.json)."""
    judged = _json("verdict.json")["headline"]
    figures = [interval(table2("Type2")["avg_delta_s"], 3)]
    for row in ("SelfEx", "SelfEx-best"):
        figures += [interval(table2(row)["avg_delta_s"], 3), interval(table2(row)["energy"], 2),
                    interval(judged[row]["avg_delta_s_lead_over_best_pattern"], 3, signed=True),
                    interval(judged[row]["energy_margin"], 2, signed=True)]
    return figures


def verdict_rows() -> list[str]:
    """docs/selfex.md's verdict table: each comparison's differences and p, from verdict.json."""
    rows = []
    for c in _json("verdict.json")["comparisons"]:
        cells = [f"{interval(c[m]['difference'], d, signed=True)} (p {c[m]['p']:.3g})"
                 for m, d in (("avg_delta_s", 3), ("net_travel", 3), ("energy", 2))]
        rows.append(f"| {c['selfex']} | {c['pattern']} | " + " | ".join(cells) + " |")
    for row, h in _json("verdict.json")["headline"].items():
        rows.append(f"| {row} | {h['avg_delta_s_above_every_pattern']} | {h['energy_within_limit']} "
                    f"| {h['headline']} | {h['net_travel_above_every_pattern']} |")
    return rows


def ensemble_figures() -> list[str]:
    """The ensemble's figures the docs quote (ensemble/ensemble.json): how many physics, starts and
    intervals; how many physics the headline fails on; τ's range; on the defaults (each MuJoCo
    version), SelfEx's avgΔS minus Type2's."""
    result = _json("ensemble/ensemble.json")
    found, settings = result["conclusions"], result["settings"]
    failed = found["rows"]["SelfEx"]["headline"].get("fails", 0)
    figures = [f"{found['physics']} physics", f"{settings['runs']} starts", f"{settings['intervals']} intervals",
               f"On all {failed} physics the headline fails" if failed == found["physics"] else f"fails on {failed}",
               f"τ from {found['kendall_tau']['min']:+.2f} to {found['kendall_tau']['max']:+.2f}"]
    for member in result["members"]:
        if member["key"] == "defaults":
            figures += [interval(c["avg_delta_s"]["difference"], 3, signed=True) for c in member["verdict"]["comparisons"]
                        if c["selfex"] == "SelfEx" and c["pattern"] == "Type2"]
    return figures


def ensemble_rows() -> list[str]:
    """The rows of docs/results/ensemble/ensemble.md's table, as docs/selfex.md copies them."""
    return [line for line in (RESULTS / "ensemble" / "ensemble.md").read_text().splitlines() if line.startswith("| ")]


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
    rows = [line for line in lines[start:] if line.startswith(("| Type", "| SelfEx |", "| SelfEx, best searched",
                                                                "| best fixed mix"))]
    return rows[:8]


@pytest.mark.parametrize("doc", ["docs/selfex.md", "README.md", "docs/reproduction.md"])
def test_docs_quote_the_committed_results(doc: str) -> None:
    text = _read(doc)
    missing = [figure for figure in quoted()[doc] if figure not in text]
    assert not missing, f"{doc} does not quote {missing} from docs/results/"


def test_the_committed_results_are_complete() -> None:
    for name in ("search/pareto.csv", "search/front.png", "search/best.json", "upper_bound.json",
                 "reproduce/table2.md", "reproduce/table2.csv", "reproduce/obstacles.md", "reproduce/summary.json",
                 "verdict.json",
                 "walls/walls.json", "walls/walls.png", "walls24/walls.json", "walls24/walls.png"):
        assert (RESULTS / name).is_file(), name
    best = _json("search/best.json")
    assert set(best) >= {"selfex", "train", "holdout", "headline"}
    judged = _json("verdict.json")
    assert set(judged["headline"]) == {"SelfEx", "SelfEx-best"} and len(judged["comparisons"]) == 10
    assert min(judged["runs"].values()) >= 20  # Table 2 as distributions: every row over 20 starts x seeds
    ensemble = _json("ensemble/ensemble.json")
    assert judged["ensemble"]["physics"] == ensemble["answers"]  # verdict.json answers the headline per physics
    assert (RESULTS / "ensemble" / "ensemble.md").is_file() and not ensemble["errors"] and not ensemble["left_out"]
