"""The figures the docs quote from the search, the best fixed mix found and the walls match docs/results/."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from selfex_marl.experiments.fixed_mix import study as fixed_mix

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"


def _read(name: str) -> str:
    return (ROOT / name).read_text()


def _json(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def quoted() -> dict[str, list[str]]:
    """Each doc -> the strings it must contain, formatted from the result files."""
    best = _json("search-pareto/best.json")
    search, holdout, target = best["search"], best["holdout"], best["target"]
    default = search["default"]["holdout"]
    verdict = [
        f"{search['trials']} trials",
        f"{holdout['energy_mean']:.2f}", f"{holdout['avg_delta_s_mean']:.3f}",
        *fixed_mix_figures(),
    ]
    return {
        "docs/selfex.md": [*verdict, f"{default['energy_mean']:.2f}", f"{default['avg_delta_s_mean']:.3f}",
                           f"{target['best_pattern_avg_delta_s']:.3f}", f"{target['energy_limit']:.2f}",
                           *walls_rows(), *verdict_rows(), *headline_figures(), *constrained_figures(),
                           *ensemble_figures(), *ensemble_rows(),
                           *(stuck_share(folder, "SelfEx default") for folder in ("walls", "walls24"))],
        "README.md": [*verdict, *headline_figures(), stuck_share("walls24", "SelfEx default"), *physics_figures(),
                      *engine_figures()],
        "docs/calibration.md": [*knob_map_rows(), *family_rows()],
        "docs/marl.md": ppo_messages_rows(),
        "docs/physics.md": [*option_rows(), *evaluation_rows("engines")],
        "docs/reproduction.md": [f"{_json('upper_bound.json')['best']['avg_delta_s']:.3f}",
                                 f"trial {_json('search/best.json')['trial']}", *reproduce_rows(), *headline_figures(),
                                 *fixed_mix_figures(), *fixed_mix_run(), *ensemble_figures()[:3]],
    }


def ppo_messages_rows() -> list[str]:
    """The table of marl/ppo-messages/summary.md (every controller's row), and its paired difference
    of the two message widths, as examples/ppo_messages.py wrote them."""
    lines = (RESULTS / "marl" / "ppo-messages" / "summary.md").read_text().splitlines()
    return [line for line in lines if line.startswith("| ") and ("−" not in line or "width 4 − PPO, width 0" in line)]


def knob_map_rows() -> list[str]:
    """The knob map's table (physics/knob_map.json), as ``format_map`` renders it."""
    from selfex_marl.experiments.calibration.knob_map import format_map

    return [line for line in format_map(_json("physics/knob_map.json")).splitlines() if line.startswith("| ")]


def family_rows() -> list[str]:
    """The family searches (physics/family*.json): the first's trial count and each one's best per
    joint model, as the report prints them; and each evaluation on 20 unseen starts
    (physics/evaluate_*.json): its rows."""
    from selfex_marl.experiments.calibration.report import format_family_report

    report = _json("physics/family.json")
    rows = [line for name in ("family", "family_twist", "family_universal_z")
            for line in format_family_report(_json(f"physics/{name}.json")).splitlines()
            if line.endswith(("| no |", "| yes |"))]
    return [f"{report['trials']} trials", *rows, *evaluation_rows()]


def evaluation_rows(folder: str = "physics") -> list[str]:
    """One row per FOLDER/evaluate_NAME.json: each pattern's mean [95 % interval], τ, the largest error."""
    rows = []
    for path in sorted((RESULTS / folder).glob("evaluate_*.json")):
        report = json.loads(path.read_text())
        cells = " | ".join(f"{p['mean']:.3f} [{p['interval']['low']:.3f}, {p['interval']['high']:.3f}]"
                           for p in report["patterns"].values())
        rows.append(f"| {path.stem.removeprefix('evaluate_')} | {cells} | {report['kendall_tau']:+.2f} | "
                    f"{report['max_relative_error']:.0%} |")
    return rows


def physics_figures() -> list[str]:
    """What the README says of the physics: the default's Type2 and Type4 on unseen starts, its τ,
    and the family search's size."""
    default = _json("physics/evaluate_default.json")
    rows = [f"{default['patterns'][n]['mean']:.3f} [{default['patterns'][n]['interval']['low']:.3f}, "
            f"{default['patterns'][n]['interval']['high']:.3f}]" for n in ("Type2", "Type4")]
    return [*rows, f"τ {default['kendall_tau']:+.2f}".replace("-", "−"),
            f"{sum(_json(f'physics/{n}.json')['trials'] for n in ('family', 'family_twist', 'family_universal_z'))} "
            "trials in three studies"]


def engine_figures() -> list[str]:
    """What the README says of the second engine: Type2's and Type4's means on Bullet, ball and twist joints."""
    rows = []
    for name in ("bullet", "bullet_twist"):
        patterns = _json(f"engines/evaluate_{name}.json")["patterns"]
        rows += [f"{patterns[n]['mean']:.3f} [{patterns[n]['interval']['low']:.3f}, {patterns[n]['interval']['high']:.3f}]"
                 for n in ("Type2", "Type4")]
    return [*rows, *bullet_verdict_figures(), *bullet_calibrated_figures()]


def bullet_verdict_figures() -> list[str]:
    """The headline on Bullet (engines/reproduce-bullet): SelfEx's EnC_tot and avgΔS, Type2's, the
    search's best's avgΔS, and SelfEx's shortfall against Type2, as the README gives them."""
    import csv

    with (RESULTS / "engines/reproduce-bullet/table2.csv").open() as table:
        rows = {row["label"]: row for row in csv.DictReader(table) if row["section"] == "table2"}

    def cell(label: str, measure: str, digits: int) -> str:
        row = rows[label]
        return (f"{float(row[measure + '_mean']):.{digits}f} [{float(row[measure + '_low']):.{digits}f}, "
                f"{float(row[measure + '_high']):.{digits}f}]")

    lead = _json("engines/reproduce-bullet/verdict.json")["headline"]["SelfEx"]["avg_delta_s_lead_over_best_pattern"]
    return [cell("SelfEx", "energy", 2), cell("SelfEx", "avg_delta_s", 3), cell("Type2", "avg_delta_s", 3),
            cell("SelfEx-best", "avg_delta_s", 3), f"{-lead['mean']:.3f} [{-lead['high']:.3f}, {-lead['low']:.3f}]"]


def bullet_calibrated_figures() -> list[str]:
    """The README's table of the headline on Bullet's calibrated physics
    (engines/reproduce-bullet-calibrated): Type4's avgΔS, and per SelfEx row its avgΔS, its lead
    over Type4, its EnC_tot and its margin under the limit."""
    import csv

    folder = "engines/reproduce-bullet-calibrated"
    with (RESULTS / folder / "table2.csv").open() as table:
        rows = {row["label"]: row for row in csv.DictReader(table) if row["section"] == "table2"}
    headline = _json(f"{folder}/verdict.json")["headline"]

    def cell(label: str, measure: str, digits: int) -> str:
        row = rows[label]
        return (f"{float(row[measure + '_mean']):.{digits}f} [{float(row[measure + '_low']):.{digits}f}, "
                f"{float(row[measure + '_high']):.{digits}f}]")

    def signed(value: dict, digits: int) -> str:
        return f"{value['mean']:+.{digits}f} [{value['low']:+.{digits}f}, {value['high']:+.{digits}f}]"

    figures = [cell("Type4", "avg_delta_s", 3)]
    for label, name in (("SelfEx", "the paper's constants"), ("SelfEx-best", "Bullet's own search's best")):
        assert headline[label]["best_pattern"] == "Type4"
        figures.append(f"| {name} | {cell(label, 'avg_delta_s', 3)} | "
                       f"{signed(headline[label]['avg_delta_s_lead_over_best_pattern'], 3)} | "
                       f"{cell(label, 'energy', 2)} | {signed(headline[label]['energy_margin'], 2)} |")
    return figures


def option_rows() -> list[str]:
    """Each variant's costs and anchor gap in physics/options.json, as docs/physics.md's table gives them."""
    variants = _json("physics/options.json")["variants"]
    return [f"| {v['us_per_step']['10']:.0f} | {v['us_per_step']['80']:.0f} | "
            f"{v['per_simulated_second_over_default']['10']:.2f} | {v['per_simulated_second_over_default']['80']:.2f} | "
            f"{v['max_anchor_gap']:.5f} |" for v in variants.values()]


def fixed_mix_figures() -> list[str]:
    """The best fixed mix found (fixed_mix/fixed_mix.json): its mean avgΔS and net travel over the
    starts, each ± its standard error, its EnC_tot and the evaluations it took."""
    found = _json("fixed_mix/fixed_mix.json")
    best = found["best"]
    return [f"{best['avg_delta_s']:.3f} ± {best['avg_delta_s_se']:.3f}",
            f"{best['net_travel']:.3f} ± {best['net_travel_se']:.3f}", f"EnC_tot {best['energy']:.2f}",
            f"{found['evaluations']} evaluations"]


def fixed_mix_run() -> list[str]:
    """How docs/reproduction.md says the fixed mix was searched: the command as its provenance
    records it, the starts and intervals, the stop and its two numbers, the mix."""
    found = _json("fixed_mix/fixed_mix.json")
    stop = found["stop"]
    return [" ".join(found["provenance"]["command"]), f"{len(found['starts'])} starts",
            f"{found['intervals']} intervals", f"{stop['improvement_over_last_quarter']:.4f}",
            f"{stop['noise']:.4f}", ", ".join(found["best"]["assignment"])]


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


def constrained_figures() -> list[str]:
    """docs/selfex.md's account of the constrained search: its size, convergence and test-seed figures."""
    best = _json("search/best.json")
    search, tested = best["search"], best["test"]
    judged = tested["verdict"]["headline"]["SelfEx-best"]
    row = tested["intervals"]["SelfEx-best"]
    return [f"{search['trials']} trials ({search['feasible_trials']} within the budget",
            f"from trial {search['convergence']['from_trial']}", f"{search['convergence']['gain_last_quarter']:.4f}",
            f"{search['convergence']['noise']:.4f}", f"trial {best['trial']}",
            interval(row["energy"], 2), interval(row["avg_delta_s"], 3), interval(row["net_travel"], 3),
            interval(judged["energy_margin"], 2, signed=True),
            interval(judged["avg_delta_s_lead_over_best_pattern"], 3, signed=True)]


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
    """docs/selfex.md's walls table and the stuck shares the README quotes: SelfEx's rows in both
    arenas, means with their intervals, from walls/ (40 edges) and walls24/."""
    rows = []
    for arena, folder in (("40", "walls"), ("24", "walls24")):
        means = _json(f"{folder}/walls.json")["means"]
        for label in ("SelfEx default", "SelfEx best"):
            m = means[label]
            cells = [interval(m[name], 1) for name in ("visits", "escapes")]
            cells.insert(2, percent_interval(m["escape_rate"]))
            cells += [interval(m[name], 1) for name in ("stuck_intervals", "at_wall_intervals")]
            cells.append(percent_interval(m["stuck_share"]))
            rows.append(f"| {arena} | {label} | " + " | ".join(cells) + " |")
    return rows


def percent_interval(ratio: dict | None) -> str:
    """A pooled ratio as the walls table writes it, in %; ``—`` for a row without any visit."""
    return "—" if ratio is None else interval({k: 100 * v for k, v in ratio.items()}, 0)


def stuck_share(folder: str, label: str) -> str:
    """A SelfEx row's stuck share as the prose quotes it: ``13 % [3, 27]``."""
    share = _json(f"{folder}/walls.json")["means"][label]["stuck_share"]
    return f"{100 * share['mean']:.0f} % [{100 * share['low']:.0f}, {100 * share['high']:.0f}]"


def reproduce_rows() -> list[str]:
    """Table 2's rows of the committed reproduce, as docs/results/reproduce/table2.md writes them."""
    lines = (RESULTS / "reproduce" / "table2.md").read_text().splitlines()
    start = lines.index("## Patterns and SelfEx")
    rows = [line for line in lines[start:] if line.startswith(("| Type", "| SelfEx |", "| SelfEx, best searched",
                                                                "| best fixed mix"))]
    return rows[:8]


@pytest.mark.parametrize("doc", ["docs/selfex.md", "README.md", "docs/reproduction.md", "docs/calibration.md",
                                 "docs/physics.md"])
def test_docs_quote_the_committed_results(doc: str) -> None:
    text = _read(doc)
    missing = [figure for figure in quoted()[doc] if figure not in text]
    assert not missing, f"{doc} does not quote {missing} from docs/results/"


def test_the_committed_results_are_complete() -> None:
    for name in ("search-pareto/pareto.csv", "search-pareto/front.png", "search-pareto/best.json", "upper_bound.json",
                 "search/best.json", "search/search.md", "search/convergence.csv", "search/convergence.png",
                 "fixed_mix/fixed_mix.json", "fixed_mix/convergence.csv", "fixed_mix/convergence.png",
                 "reproduce/table2.md", "reproduce/table2.csv", "reproduce/obstacles.md", "reproduce/summary.json",
                 "verdict.json",
                 "walls/walls.json", "walls/walls.png", "walls24/walls.json", "walls24/walls.png"):
        assert (RESULTS / name).is_file(), name
    assert set(_json("search-pareto/best.json")) >= {"selfex", "train", "holdout", "headline"}
    best = _json("search/best.json")
    assert set(best) >= {"selfex", "train", "validation", "test", "search"}
    assert best["search"]["trials"] >= 1000 and len(best["search"]["seeds"]) >= 5
    assert len(best["search"]["test_seeds"]) >= 20
    judged = _json("verdict.json")
    assert set(judged["headline"]) == {"SelfEx", "SelfEx-best"} and len(judged["comparisons"]) == 10
    assert min(judged["runs"].values()) >= 20  # Table 2 as distributions: every row over 20 starts x seeds
    ensemble = _json("ensemble/ensemble.json")
    assert judged["ensemble"]["physics"] == ensemble["answers"]  # verdict.json answers the headline per physics
    assert (RESULTS / "ensemble" / "ensemble.md").is_file() and not ensemble["errors"] and not ensemble["left_out"]


def test_the_committed_fixed_mix_stopped_by_its_rule_and_its_curve_is_its_json() -> None:
    found = _json("fixed_mix/fixed_mix.json")
    curve = found["convergence"]
    rows = list(csv.DictReader((RESULTS / "fixed_mix" / "convergence.csv").open()))
    assert [int(r["evaluation"]) for r in rows] == [p["evaluation"] for p in curve] == list(
        range(1, found["evaluations"] + 1))
    assert [float(r["best"]) for r in rows] == pytest.approx([p["best"] for p in curve], rel=1e-5)
    best = found["best"]
    assert curve[-1]["best"] == best[found["objective"]] and len(best["per_start"]["avg_delta_s"]) == len(
        found["starts"]) >= 3
    values = [p["best"] for p in curve]
    stalled = fixed_mix.stalled(values, best[f"{found['objective']}_se"], found["min_evaluations"])
    assert (found["stop"]["reason"] == "stalled") == stalled
    assert found["stop"]["reason"] == "stalled" or found["evaluations"] == found["max_evaluations"]

