"""``selfex ensemble``: Table 2's ranking and the headline's verdict on an ensemble of physics.

The paper gives no physical constants, so the calibrated defaults are one plausible
physics among several. The ensemble: the defaults, the calibration's candidates
(``docs/results/calibration/candidate50_*.json``; one equal to the defaults is merged
into it), and each calibrated constant (those ``selfex calibrate`` searches) moved by
±5 % with the others at the defaults. A MuJoCo version is not a member: the command
runs the members under the MuJoCo it finds, so run it again on the same ``--out``
under another version (``scripts/selfex-mujoco VERSION ensemble ...``) and the table
holds both.

Per member, under ``--out DIR/mujoco-VERSION/MEMBER/`` (on Bullet ``pybullet-VERSION/``), the rows the verdict needs
(the five patterns, SelfEx, and with ``--best`` SelfEx-best) run over the same starts ×
seeds as in ``selfex reproduce``, with the same run files and keys: an interrupted
ensemble resumes, and a rerun computes only the runs whose key changed. Then
``member.json`` holds the member's rows, verdict, pattern ranking and τ. The table
(``ensemble.md``, ``ensemble.json``) holds the members run now and every other
``member.json`` under ``--out`` (an earlier command's, another MuJoCo version's) made
with the same settings, physics and sources.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Sequence

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig, settings_changes
from selfex_marl.experiments.ensemble import report as ensemble_report
from selfex_marl.experiments.common import tables
from selfex_marl.experiments.common import verdict
from selfex_marl.experiments.common.starts import StartNoise
from selfex_marl.experiments.common.rows import BEST_ROW, PATTERN_ROWS, SELFEX_ROW, plan_runs
from selfex_marl.experiments.common.run_store import (
    CODE_PATHS,
    TABLE,
    RunSpec,
    prepare_out,
    remove_stale,
    run_all,
    split_cached,
)
from selfex_marl.provenance import ENGINE_PACKAGES, provenance, versions
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import code_digest, ensure_writable, exclusive_lock, write_json, write_result, write_text
from selfex_marl.runtime.pre_experiment import PreExperimentConfig, cache_key, run_pre_experiment

LOG = logging.getLogger(__name__)

STEP = 0.05
"""The relative step of each calibrated constant."""
LOCK_FILE = ".ensemble.lock"
MEMBER_FILE = "member.json"


def engine_version(physics: CreatureConfig) -> str:
    """The version a member's runs are filed and shown under: MuJoCo's (``4.1.0``; a MuJoCo
    version is the ensemble's other axis), or on another engine its package's (``pybullet 3.2.7``)."""
    if physics.engine not in ENGINE_PACKAGES:
        return versions()["mujoco"]
    package = ENGINE_PACKAGES[physics.engine]
    return f"{package} {versions(physics.engine)[package]}"


def version_folder(physics: CreatureConfig) -> str:
    """The folder under ``--out`` of the members run under :func:`engine_version` (``mujoco-4.1.0``, ``pybullet-3.2.7``)."""
    version = engine_version(physics)
    return version.replace(" ", "-") if " " in version else f"mujoco-{version}"
ROW_LABELS = (*(row.label for row in PATTERN_ROWS), SELFEX_ROW.label, BEST_ROW.label)


@dataclass(frozen=True)
class Member:
    """One physics of the ensemble."""

    key: str
    """Its folder under ``--out`` and its name for ``--members``."""
    name: str
    """What the table shows."""
    physics: CreatureConfig
    changes: tuple[tuple[str, float], ...] = ()
    """The fields that differ from the defaults."""


@dataclass(frozen=True)
class Settings(StartNoise):
    """What runs per member: ``selfex ensemble``'s options (each field's docstring, first paragraph,
    is its ``--help``). The members start as ``start_noise`` says
    (:class:`~selfex_marl.experiments.common.starts.StartNoise`): :func:`members` of ``settings.on(base)``.

    Raises:
        ValueError: naming the first setting out of range.
    """

    runs: int = 20
    """Starts × seeds 0..RUNS-1 of every row."""
    intervals: int = 20
    """Intervals per run."""
    best: SelfExConfig | None = None
    """A best.json of selfex search: its SelfEx constants get a row ('SelfEx-best').

    The field holds those constants (None: no such row)."""
    cache_dir: Path | None = None
    """The pre-experiment's cache folder (None: the default; ``--cache-dir``, as every command's)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("runs", "intervals"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an int >= 1, got {getattr(self, name)!r}")


def read_candidate(path: Path) -> dict[str, float]:
    """The ``"params"`` (CreatureConfig fields) of a calibration candidate file.

    Raises:
        ValueError: the file cannot be read, is not JSON, or its ``"params"`` is not an object of
            CreatureConfig fields; the message names the file.
    """
    try:
        params = json.loads(path.read_text()).get("params")
    except (OSError, ValueError, AttributeError) as exc:
        raise ValueError(f"calibration candidate {str(path)!r} cannot be read as JSON: {exc}") from None
    known = {f.name for f in fields(CreatureConfig)}
    if not isinstance(params, dict) or not params or set(params) - known:
        raise ValueError(f"calibration candidate {str(path)!r}: \"params\" must be an object of CreatureConfig "
                         f"fields, got {params!r}")
    return params


def members(base: CreatureConfig, candidates: Sequence[Path], varied: Sequence[str], step: float = STEP) -> list[Member]:
    """The ensemble around ``base``: itself, each candidate (named by the letter after its file
    name's last ``_``; one equal to an earlier member is merged into it), each constant of
    ``varied`` (the command line gives the calibration's searched ones) times ``1 − step`` and ``1 + step``.

    Raises:
        ValueError: a candidate file is unreadable (:func:`read_candidate`).
    """
    found = [Member("defaults", "defaults", base)]
    for path in candidates:
        params, letter = read_candidate(path), path.stem.rsplit("_", 1)[-1]
        physics = replace(base, **params)
        same = next((i for i, m in enumerate(found) if m.physics == physics), None)
        if same is not None:
            found[same] = replace(found[same], name=f"{found[same].name} (= candidate {letter})")
            continue
        changes = tuple((k, v) for k, v in params.items() if getattr(base, k) != v)
        found.append(Member(f"candidate-{letter}", f"candidate {letter}", physics, changes))
    percent = f"{100 * step:g}%"
    for name in varied:
        for sign, word, mark in ((-1, "minus", "−"), (1, "plus", "+")):
            value = round(getattr(base, name) * (1 + sign * step), 6)
            found.append(Member(f"{name}-{word}{100 * step:g}", f"{name} {mark}{percent} ({value:g})",
                                replace(base, **{name: value}), ((name, value),)))
    return found


def plan(selfex: SelfExConfig, settings: Settings) -> dict[str, Any]:
    """What a member's results depend on besides its physics and the versions (the sources that
    run it included): a ``member.json`` joins the table only if its plan is this one."""
    return {"runs": settings.runs, "intervals": settings.intervals, "selfex": asdict(selfex),
            "best": None if settings.best is None else asdict(settings.best), "code": code_digest(CODE_PATHS)}


def prepare(physics: CreatureConfig, selfex: SelfExConfig, cache_dir: str | None) -> str:
    """Runs (or finds cached) the pre-experiment of ``physics`` in a worker; returns its key."""
    return run_pre_experiment(physics, selfex, cache_dir=Path(cache_dir) if cache_dir else None).key


def _pre_experiments(chosen: Sequence[Member], configs: Sequence[SelfExConfig], settings: Settings,
                     executor: Executor) -> dict[tuple[str, int], str]:
    """Every (member, config)'s pre-experiment key, each distinct one run once, in parallel."""
    keys = {(m.key, i): cache_key(m.physics, PreExperimentConfig(), config)
            for m in chosen for i, config in enumerate(configs)}
    futures = {}
    for m in chosen:
        for i, config in enumerate(configs):
            if keys[m.key, i] not in futures:
                futures[keys[m.key, i]] = executor.submit(prepare, m.physics, config,
                                                          str(settings.cache_dir) if settings.cache_dir else None)
    for key, future in futures.items():
        if future.result() != key:
            raise RuntimeError(f"pre-experiment key {future.result()} in a worker, {key} here: the sources differ")
    return keys


def _specs(member: Member, selfex: SelfExConfig, settings: Settings, pre: str, best_pre: str | None,
           code: str) -> list[RunSpec]:
    best = None if settings.best is None else (settings.best, best_pre)
    return [spec for spec in plan_runs(member.physics, selfex, settings.runs, settings.intervals, 1, pre, code,
                                       best=best)
            if spec.length == TABLE and spec.label in ROW_LABELS]


def summarise(member: Member, records: Sequence[dict[str, Any]], selfex: SelfExConfig,
              settings: Settings) -> dict[str, Any]:
    """What ``member.json`` holds: each row's stats, the verdict, the pattern ranking and τ."""
    edge = member.physics.cube_edge
    by_label: dict[str, list[dict[str, Any]]] = {}
    for record in records:
        by_label.setdefault(record["spec"]["label"], []).append(record)
    rows = [row for row in (*PATTERN_ROWS, SELFEX_ROW, BEST_ROW) if by_label.get(row.label)]
    measures = {row.label: tables.run_measures(by_label[row.label], edge) for row in rows}
    patterns = [row.label for row in PATTERN_ROWS]
    return {
        "key": member.key, "name": member.name, "changes": dict(member.changes),
        "mujoco": engine_version(member.physics),
        "physics": asdict(member.physics), "plan": plan(selfex, settings),
        "rows": {row.label: tables.row_stats(row, by_label[row.label], edge) for row in rows},
        **ensemble_report.ranking({name: measures[name]["avg_delta_s"] for name in patterns if name in measures}),
        "verdict": verdict.verdict(measures, [SELFEX_ROW.label, BEST_ROW.label], patterns),
        "compute_seconds": round(sum(r.get("wall_seconds", 0.0) for r in records), 1),
    }


def gather(out: Path, ran: Sequence[dict[str, Any]], ensemble: Sequence[Member], selfex: SelfExConfig,
           settings: Settings) -> tuple[list[dict[str, Any]], list[str]]:
    """The members run now and every other ``member.json`` under ``out`` (an earlier command's, another
    MuJoCo version's) with the same plan and physics, ordered by version (this one first), then as
    :func:`members` orders them; and one line per file left out."""
    order = {m.key: i for i, m in enumerate(ensemble)}
    physics = {m.key: asdict(m.physics) for m in ensemble}
    mujoco, now = engine_version(ensemble[0].physics), {entry["key"] for entry in ran}
    found, left_out = list(ran), []
    for path in sorted(out.glob(f"*/*/{MEMBER_FILE}")):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            left_out.append(f"{path}: unreadable ({exc})")
            continue
        if data.get("mujoco") == mujoco and data.get("key") in now:
            continue
        if data.get("plan") != plan(selfex, settings) or data.get("key") not in physics or settings_changes(
                {"config": data.get("physics")}, {"config": physics[data["key"]]}):
            left_out.append(f"{path}: made with other settings, physics or sources than this command's")
            continue
        found.append(data)
    found.sort(key=lambda d: (d["mujoco"] != mujoco, d["mujoco"], order[d["key"]]))
    return found, left_out


def run(out: Path, chosen: Sequence[Member], ensemble: Sequence[Member], selfex: SelfExConfig, settings: Settings,
        executor: Executor, *, allow_version_mix: bool = False) -> dict[str, Any]:
    """Runs (or reuses) every run of the ``chosen`` members under ``out``, writes each ``member.json``,
    then ``ensemble.json`` and ``ensemble.md``; returns ``ensemble.json``'s content.

    Raises:
        OSError: ``out`` is a file or cannot be written.
        BlockingIOError: another ensemble holds ``out``'s lock.
        ValueError: a member does not start as ``settings.start_noise`` says.
        VersionMismatch: a member's folder was made with other versions (unless ``allow_version_mix``).
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    started = time.perf_counter()
    if settings.start_noise is not None and any(m.physics != settings.on(m.physics) for m in ensemble):
        raise ValueError(f"the members must start at start noise {settings.start_noise:g}: make them "
                         "with members(settings.on(base), ...)")
    here = out / version_folder(ensemble[0].physics)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {str(out)!r} exists and is not a folder")
    ensure_writable(out / "ensemble.json", "--out")
    with exclusive_lock(out / LOCK_FILE, f"--out {str(out)!r}"):
        folders = {m.key: prepare_out(here / m.key, allow_version_mix) for m in chosen}
        for runs_dir in folders.values():
            remove_stale(runs_dir)
        configs = [selfex, *([settings.best] if settings.best is not None else [])]
        code, ran, errors, computed = code_digest(CODE_PATHS), [], [], 0
        with executor:
            pre = _pre_experiments(chosen, configs, settings, executor)
            for number, m in enumerate(chosen, 1):
                specs = _specs(m, selfex, settings, pre[m.key, 0], pre.get((m.key, 1)), code)
                records, todo = split_cached(specs, folders[m.key])
                LOG.info("%s (%d of %d): %d runs, %d reused", m.name, number, len(chosen), len(specs), len(records))
                new, failed = run_all(todo, executor, settings.cache_dir, len(records), len(specs), m.key)
                records.update(new)
                computed, errors = computed + len(new), errors + [f"{m.key}: {e}" for e in failed]
                summary = summarise(m, [records[s.file_name] for s in specs if s.file_name in records], selfex, settings)
                write_result(folders[m.key].parent / MEMBER_FILE, summary, m.physics, selfex)
                ran.append(summary)
    entries, left_out = gather(out, ran, ensemble, selfex, settings)
    here_now = {e["key"] for e in entries if e["mujoco"] == engine_version(ensemble[0].physics)}
    result = {
        "settings": {**plan(selfex, settings), "start_noise": ensemble[0].physics.reset_noise_scale,
                     "executor": executor.describe()},
        "members": entries, "answers": ensemble_report.answers(entries),
        "not_run": [m.name for m in ensemble if m.key not in here_now],
        "conclusions": ensemble_report.conclusions(entries), "left_out": left_out,
        "compute_seconds": round(sum(e["compute_seconds"] for e in entries), 1),
        "wall_seconds": round(time.perf_counter() - started, 1), "runs_computed": computed, "errors": errors,
    }
    write_result(out / "ensemble.json", result, ensemble[0].physics, selfex)
    write_text(out / "ensemble.md", ensemble_report.format_table(result))
    return result


def read_verdict(path: Path) -> dict[str, Any]:
    """A ``verdict.json`` of ``selfex reproduce``, to add the ensemble's answers to.

    Raises:
        ValueError: ``path`` cannot be read or does not hold a verdict (no ``"headline"`` object).
    """
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--verdict {str(path)!r} cannot be read as JSON: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("headline"), dict):
        raise ValueError(f"--verdict {str(path)!r} is not a verdict.json of selfex reproduce: no \"headline\" object")
    return data


def add_to_verdict(path: Path, data: dict[str, Any], result: dict[str, Any]) -> None:
    """Writes ``data`` (:func:`read_verdict`) back to ``path`` with an ``"ensemble"`` entry: the
    headline per physics (``result["answers"]``), the conclusions, the settings and what made them."""
    write_json(path, {**data, "ensemble": {"physics": result["answers"], "conclusions": result["conclusions"],
                                           "settings": result["settings"], "provenance": provenance()}})
