"""The calibration's report: the best trial of a study, and the text ``selfex calibrate`` prints.

The study itself (the search space, the objective, the starts) is
:mod:`selfex_marl.experiments.calibration.constants`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import optuna

from selfex_marl.config import default_fields


class NoFiniteTrial(ValueError):
    """A study has no completed trial without a physics blow-up: nothing to report."""


def best_report(study: optuna.Study) -> dict[str, Any]:
    """Returns the best finite trial's constants and summary (:func:`~selfex_marl.experiments.calibration.constants.summarise`), as plain data.

    Raises:
        NoFiniteTrial: the study has no completed trial without a physics blow-up.
    """
    good = [
        t for t in study.trials
        if t.state == optuna.trial.TrialState.COMPLETE and "summary" in t.user_attrs
    ]
    if not good:
        raise NoFiniteTrial(f"study {study.study_name!r} has no completed trial without a physics error")
    best = min(good, key=lambda t: (t.value, t.number))
    blown = sum(1 for t in study.trials if "physics_error" in t.user_attrs)
    return {
        "study_name": study.study_name,
        "trials": sum(1 for t in study.trials if t.state.is_finished()),
        "physics_errors": blown,
        "settings": study.user_attrs.get("settings"),
        "best_trial": best.number,
        "params": dict(best.params),
        **best.user_attrs["summary"],
    }


def physics_flags(params: Mapping[str, Any]) -> str:
    """Returns the ``--physics FIELD=VALUE`` flags that set ``params`` (a vector as ``a,b,...``)."""
    def text(value: Any) -> str:
        if isinstance(value, (list, tuple)):
            return ",".join(repr(float(v)) for v in value)
        return "none" if value is None else str(value) if isinstance(value, str) else repr(value)
    return " ".join(f"--physics {name}={text(value)}" for name, value in params.items())


def reproduce_command(report: Mapping[str, Any]) -> str:
    """The ``selfex calibrate --evaluate`` command line that scores the best trial again.

    It sets the searched constants, every fixed physics field the study ran with that
    differs from the defaults, and the study's intervals, starts and seed: all a score
    depends on.
    """
    settings = report.get("settings") or {}
    defaults = default_fields()  # vectors as the study stored them
    config = json.loads(json.dumps(settings.get("config", {})))
    fixed = {k: v for k, v in config.items() if defaults.get(k) != v}
    flags = physics_flags({**fixed, **report["params"]})
    tail = " ".join(f"--{name} {settings[name]}" for name in ("intervals", "conditions", "seed") if name in settings)
    return " ".join(part for part in ("selfex", flags, "calibrate --evaluate", tail) if part)


def tau_text(value: float | None) -> str:
    """Kendall τ as text: signed, two decimals, or "undefined"."""
    return "undefined" if value is None else f"{value:+.2f}"


def format_summary(report: Mapping[str, Any]) -> list[str]:
    """The per-pattern table and the ranking of a :func:`~selfex_marl.experiments.calibration.constants.summarise`-like report."""
    starts = len(report.get("per_condition", ()))
    lines = [
        f"| MP | avgΔS (mean [95 % interval] over {starts} starts) | min-max over starts | paper | rel. error "
        "| log error |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, row in report["patterns"].items():
        interval = row.get("interval")
        mean = f"{row['mean']:.3f}" + (f" [{interval['low']:.3f}, {interval['high']:.3f}]" if interval else "")
        lines.append(
            f"| {name} | {mean} | {row['min']:.3f}-{row['max']:.3f} | {row['target']:.2f} "
            f"| {row['relative_error']:+.1%} | {row['log_error']:.2f} |"
        )
    order = sorted(report["patterns"], key=lambda n: -report["patterns"][n]["mean"])
    lines += ["", f"ranking: {' > '.join(order)}; Kendall τ against Table 2 {tau_text(report['kendall_tau'])}",
              f"error (mean squared log ratio over patterns and starts): {report['error']:.4f}"]
    if "max_relative_error" in report:
        lines.append(f"largest relative error of a pattern's mean: {report['max_relative_error']:.1%}")
    return lines


def format_report(report: Mapping[str, Any]) -> str:
    """Formats :func:`best_report` for the terminal."""
    lines = [
        f"study {report['study_name']!r}: {report['trials']} trials "
        f"({report['physics_errors']} physics errors); best is trial {report['best_trial']}",
        "",
        "best constants:",
    ]
    lines += [f"  {name} = {value!r}" for name, value in report["params"].items()]
    lines += ["", *format_summary(report)]
    lines += ["", "reproduce with:", f"  {reproduce_command(report)}"]
    return "\n".join(lines)


def format_evaluation(report: Mapping[str, Any]) -> str:
    """Formats :func:`evaluate` for the terminal."""
    lines = [f"constants: {physics_flags(report['params'])}", "", *format_summary(report)]
    if "sensitivity" in report:
        step = report["sensitivity_step"]
        names = list(report["patterns"])
        lines += ["", f"avgΔS with one constant at ×(1 ∓ {step:g}):", "",
                  "| constant | " + " | ".join(names) + " | τ |", "|---|" + "---:|" * (len(names) + 1)]
        for field_name, sides in report["sensitivity"].items():
            for sign, summary in sides.items():
                cells = " | ".join(f"{summary['patterns'][n]['mean']:.3f}" for n in names)
                lines.append(f"| {field_name} {sign}{step:.0%} | {cells} | {tau_text(summary['kendall_tau'])} |")
    return "\n".join(lines)


def family_command(best: Mapping[str, Any], conditions: int = 20, seed: int = 1) -> str:
    """The ``selfex calibrate --evaluate`` line that scores a family candidate on Table 2's 50
    intervals from ``conditions`` drawn starts the search never saw (seed ``seed``)."""
    defaults = default_fields()
    flags = physics_flags({k: v for k, v in best["physics"].items() if defaults.get(k) != v})
    tail = f"calibrate --evaluate --intervals 50 --conditions {conditions} --seed {seed} --drawn-starts"
    return " ".join(part for part in ("selfex", flags, tail) if part)


def format_family_report(report: Mapping[str, Any]) -> str:
    """Formats :func:`~selfex_marl.experiments.calibration.family.family_report` for the terminal."""
    settings = report.get("settings") or {}
    lines = [
        f"study {report['study_name']!r}: {report['trials']} trials, rungs {', '.join(settings.get('rungs', []))} "
        f"(starts x intervals): {report['complete']} scored on the last rung, {report['pruned']} pruned, "
        f"{report['physics_errors']} physics errors; {report['seconds'] / 3600:.2f} h of trial wall time",
    ]
    best = report["best"]
    if best is None:
        return "\n".join(lines + ["no trial reached the last rung yet"])
    lines += ["", "best per joint model (last rung):", "",
              "| joint | trial | score | largest rel. error | τ | goal met |", "|---|---:|---:|---:|---:|---|"]
    for model, entry in report["best_per_joint"].items():
        lines.append(f"| {model} | {entry['trial']} | {entry['score']:.3f} | {entry['max_relative_error']:.1%} "
                     f"| {tau_text(entry['kendall_tau'])} | {'yes' if entry['meets_goal'] else 'no'} |")
    lines += ["", f"best: trial {best['trial']} ({best['params']['joint_model']}), score {best['score']:.3f}", "",
              *format_summary(best), "", "score it on 20 starts the search never saw:", f"  {family_command(best)}"]
    return "\n".join(lines)
