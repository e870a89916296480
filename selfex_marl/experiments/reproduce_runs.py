"""The runs of ``selfex reproduce``: what to run, how one run is keyed, run and saved.

Every run is described by a :class:`RunSpec`, a plain value that crosses to a worker
process. A worker (:func:`play_run`, on any :class:`~selfex_marl.runtime.executor.Executor`)
plays it through :func:`~selfex_marl.runtime.runner.run_episode` with a
:class:`~selfex_marl.experiments.obstacles.WallContactObserver`; :func:`run_specs` writes
its JSON file (atomically) the moment it comes back. The file stores a key, a digest of
everything the result depends on, so a later command reuses exactly the files whose key
still matches and reruns the others.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from selfex_marl import __version__
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.runtime.registry import BUILTIN, resolve_controller
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.frames import ground_xz
from selfex_marl.experiments.obstacles import WallContactObserver
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.provenance import provenance, versions
from selfex_marl.runtime import run_episode
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import write_json

RECORD_FORMAT = 1
"""Bumped whenever what a run file holds changes, so old files are recomputed."""

CODE_PATHS = (
    "config.py", "patterns.py", "observation.py", "envs", "agents", "messaging",
    "runtime",
    "experiments/obstacles.py", "experiments/reproduce_runs.py",
)
"""The package sources a run executes (relative to the package): their digest is part of
a run's key, so editing the simulation or SelfEx invalidates saved runs, and editing the
tables, the figures or unrelated modules does not."""

TABLE = "table"
LONG = "long"


@dataclass(frozen=True)
class Row:
    """One row of the comparison: a pattern, SelfEx, or a SelfEx ablation."""

    label: str
    """Short id, used in file names and the CSV."""
    title: str
    """What the Markdown table shows."""
    controller: str
    """``"selfex"``, a pattern name, or another controller's name (an extra row)."""
    selfex_changes: tuple[tuple[str, object], ...] = ()
    """SelfExConfig fields changed from the base configuration (ablations)."""

    def selfex_config(self, base: SelfExConfig) -> SelfExConfig | None:
        """The SelfEx constants of this row, or None for a pattern."""
        if not resolve_controller(self.controller).takes("selfex"):
            return None
        return replace(base, **dict(self.selfex_changes))


PATTERN_ROWS = tuple(Row(name, name, name) for name in PATTERN_NAMES)
SELFEX_ROW = Row("SelfEx", "SelfEx", "selfex")
BEST_ROW = Row("SelfEx-best", "SelfEx, best searched configuration", "selfex")
"""SelfEx with the constants of a ``best.json`` of ``selfex search`` (``selfex reproduce --best FILE``)."""
ABLATION_ROWS = (
    Row("SelfEx-internal", "SelfEx, internal network only (K_ext = 0)", "selfex", (("k_ext", 0.0),)),
    Row("SelfEx-external", "SelfEx, external network only (K_int = 0)", "selfex", (("k_int", 0.0),)),
    Row("SelfEx-no-mutation", "SelfEx without α/β mutation", "selfex", (("mutation", False),)),
)
FIXED_MIX_ROW = Row("fixed-mix", "best fixed mix (offline search, plain start)", "open-loop")
"""The open-loop mix of Table 1 columns found by ``selfex upper-bound`` (CMA-ES, EnC_tot <= 10, from
the plain start), played from every start: an upper bound at the start it was searched on only."""
ROWS = (*PATTERN_ROWS, SELFEX_ROW, *ABLATION_ROWS)


def extra_rows(controllers: list[str] | tuple[str, ...]) -> tuple[Row, ...]:
    """One row per further controller (``selfex reproduce --controller NAME``), checked now.

    Raises:
        ValueError: an unknown or unloadable controller, a built-in (it has its row), or a
            name given twice.
    """
    for name in controllers:
        if name in BUILTIN:
            raise ValueError(f"--controller {name}: a built-in controller has its own row already")
        resolve_controller(name)
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"--controller given twice: {sorted(n for n in controllers if controllers.count(n) > 1)}")
    return tuple(Row(name.replace(":", "-").replace("/", "-"), name, name) for name in controllers)


def controller_code(name: str) -> str:
    """A digest of the source file of a controller that is not part of this package ("" for a built-in).

    Part of a run's key, so editing your controller reruns its rows.
    """
    if name in BUILTIN:
        return ""
    factory = resolve_controller(name).factory
    try:
        source = Path(inspect.getsourcefile(factory) or "").read_bytes()
    except (TypeError, OSError):
        return "unknown"
    return hashlib.sha256(source).hexdigest()[:20]


@dataclass(frozen=True)
class RunSpec:
    """One episode to run: a row, a seed, a length."""

    label: str
    controller: str
    seed: int
    intervals: int
    length: str
    """``"table"`` (Table 2 and the ablations) or ``"long"`` (Figure 6 and the walls)."""
    physics: CreatureConfig
    selfex: SelfExConfig | None
    pre_experiment_key: str | None
    """The pre-experiment cache the repertoires come from (SelfEx only)."""
    code: str = ""
    """:func:`code_digest` of the sources that ran it, taken once by the parent."""
    forces: tuple[tuple[tuple[float, ...], ...], ...] | None = None
    """Per unit, the (P, N) forces of an open-loop controller (``controller="open-loop"``)."""
    controller_code: str = ""
    """:func:`controller_code` of a controller outside the package."""

    def options(self, cache_dir: str | None = None) -> dict[str, Any]:
        """The controller's options: SelfEx's constants and the pre-experiment's cache folder,
        the open-loop forces, or none."""
        if self.forces is not None:
            return {"forces": self.forces}
        if self.selfex is not None:
            return {"selfex": asdict(self.selfex), **({"cache_dir": cache_dir} if cache_dir else {})}
        return {}

    @property
    def file_name(self) -> str:
        """The run file's name under ``runs/``."""
        return f"{self.label}-{self.length}-seed{self.seed}.json"

    def describe(self) -> dict[str, Any]:
        """Everything the result depends on, as JSON-ready values (the numeric libraries' versions too)."""
        return {
            "label": self.label, "controller": self.controller, "seed": self.seed,
            "intervals": self.intervals, "length": self.length,
            "physics": asdict(replace(self.physics, max_intervals=self.intervals)),
            "selfex": asdict(self.selfex) if self.selfex is not None else None,
            "pre_experiment": self.pre_experiment_key,
            "format": RECORD_FORMAT, "version": __version__, "code": self.code, "versions": versions(),
            **({"forces": self.forces} if self.forces is not None else {}),
            **({"controller_code": self.controller_code} if self.controller_code else {}),
        }

    @property
    def key(self) -> str:
        """A digest of :meth:`describe`: equal keys, equal results."""
        blob = json.dumps(self.describe(), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:20]


def varied(physics: CreatureConfig) -> bool:
    """Whether a seed changes a deterministic controller's run: a jittered start or perturbations."""
    return physics.reset_noise_scale > 0 or physics.perturbation_probability > 0


def plan_runs(
    physics: CreatureConfig, selfex: SelfExConfig, runs: int, intervals: int, long_intervals: int,
    pre_experiment_key: str, code: str = "", extra: tuple[Row, ...] = (),
    best: tuple[SelfExConfig, str] | None = None, mix: np.ndarray | None = None,
) -> list[RunSpec]:
    """Every run of a reproduction, in the order they are reported.

    Every row runs over seeds 0..runs-1, each seed its own start when ``physics`` jitters
    starts (``reset_noise_scale > 0``). Patterns and the fixed mix are deterministic from one
    start without perturbations (the paper's footnote 2), so from the plain start they run
    once (seed 0). ``best``: the best searched SelfEx constants and their pre-experiment
    key (a :data:`BEST_ROW`); ``mix``: the (n, 2, 3) forces of the :data:`FIXED_MIX_ROW`.
    """
    fixed_seeds = range(runs) if varied(physics) else range(1)
    forces = None if mix is None else tuple(tuple(tuple(float(f) for f in phase) for phase in unit) for unit in mix)
    specs: list[RunSpec] = []

    def add(row: Row, seed: int, length: str, base: SelfExConfig = selfex, key: str = pre_experiment_key,
            row_forces: tuple | None = None) -> None:
        config = row.selfex_config(base)
        specs.append(RunSpec(
            row.label, row.controller, seed, intervals if length == TABLE else long_intervals, length,
            physics, config, key if config is not None else None, code,
            forces=row_forces, controller_code=controller_code(row.controller),
        ))

    for row in PATTERN_ROWS:
        for seed in fixed_seeds:
            add(row, seed, TABLE)
    for seed in range(runs):
        add(SELFEX_ROW, seed, TABLE)
    if best is not None:
        for seed in range(runs):
            add(BEST_ROW, seed, TABLE, *best)
    if forces is not None:
        for seed in fixed_seeds:
            add(FIXED_MIX_ROW, seed, TABLE, row_forces=forces)
    for row in (*ABLATION_ROWS, *extra):
        for seed in range(runs):
            add(row, seed, TABLE)
    for row in (SELFEX_ROW, *PATTERN_ROWS):
        add(row, 0, LONG)
    return specs


def load_record(path: Path, key: str) -> dict[str, Any] | None:
    """The run file at ``path`` if it exists, parses, and holds ``key``; else None."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("key") != key:
        return None
    return record


def play_run(spec: RunSpec, cache_dir: str | None) -> dict[str, Any]:
    """Plays ``spec`` and returns its record (the caller writes it: on Ray this runs elsewhere).

    SelfEx repertoires come from the pre-experiment cache, which the parent filled before
    starting the workers (a worker on another machine computes the same one itself).
    """
    started = time.perf_counter()
    walls = WallContactObserver()
    result = run_episode(spec.controller, replace(spec.physics, max_intervals=spec.intervals), spec.seed,
                         options=spec.options(cache_dir), observers=[walls])
    unit_xz = np.round(ground_xz(np.stack(result.positions)), 5)
    return {
        "key": spec.key,
        "spec": spec.describe(),
        "result": result.to_json(),
        "unit_xz": unit_xz.tolist(),
        "walls": {"contact": walls.contact, "units_in_contact": walls.units_in_contact,
                  "clearance": [round(c, 5) for c in walls.clearance]},
        "wall_seconds": round(time.perf_counter() - started, 3),
        "provenance": provenance(spec.describe()),
    }


def run_specs(
    executor: Executor, todo: Sequence[tuple[RunSpec, Path]], cache_dir: Path | None,
    on_done: Callable[[RunSpec, dict[str, Any] | None], None] | None = None,
) -> tuple[dict[Path, dict[str, Any]], list[str]]:
    """Runs ``todo`` on ``executor``; writes each record to its path (atomically) as it arrives.

    Args:
        on_done: called after each run with its record (None when it failed), e.g. a progress bar.

    Returns:
        Records by path, and one error line per run that raised (the others are kept).

    Raises:
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    records: dict[Path, dict[str, Any]] = {}
    errors: list[str] = []
    # Longest runs first: the workers finish sooner when the big ones do not come last.
    ordered = sorted(todo, key=lambda item: -item[0].intervals)
    futures: dict[Future, tuple[RunSpec, Path]] = {}
    try:
        for spec, path in ordered:
            futures[executor.submit(play_run, spec, str(cache_dir) if cache_dir else None)] = (spec, path)
        for future in as_completed(futures):
            spec, path = futures[future]
            try:
                record = future.result()
            except Exception as exc:  # one broken run must not lose the others
                errors.append(f"{path.name}: {type(exc).__name__}: {exc}")
                record = None
            else:
                write_json(path, record)
                records[path] = record
            if on_done is not None:
                on_done(spec, record)
    except KeyboardInterrupt:
        executor.stop()
        raise
    return records, errors
