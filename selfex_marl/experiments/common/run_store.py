"""The run store every experiment shares: what one run is, how it is keyed, run and saved.

Every run is described by a :class:`RunSpec`, a plain value that crosses to a worker
process. A worker (:func:`play_run`, on any :class:`~selfex_marl.runtime.executor.Executor`)
plays it through :func:`~selfex_marl.runtime.runner.run_episode` (a spec with faults, over tcp:
:attr:`RunSpec.faults`) with a
:class:`~selfex_marl.experiments.common.obstacles.WallContactObserver`; :func:`run_specs` writes
its JSON file (atomically) the moment it comes back. The file stores a key, a digest of
everything the result depends on, so a later command reuses exactly the files whose key
still matches and reruns the others. Every study names its run files one way,
:func:`run_path` (``LABEL-LENGTH-seedSEED-KEY.json``: runs of one row and seed but other
settings, e.g. a search's trials, sit side by side). :func:`prepare_out` readies an ``--out``
folder (refusing one made with other versions, renaming the run files of an earlier naming:
:func:`adopt_earlier_names`), :func:`run_all` runs a list with a progress bar.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
import re
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from selfex_marl import __version__
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.runtime.registry import BUILTIN, resolve_controller
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.frames import ground_xz
from selfex_marl.experiments.common.obstacles import WallContactObserver
from selfex_marl.provenance import check_versions, provenance, versions
from selfex_marl.runtime import run_episode
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import ensure_writable, write_json

LOG = logging.getLogger(__name__)

RECORD_FORMAT = 1
"""Bumped whenever what a run file holds changes, so old files are recomputed."""

CODE_PATHS = (
    "config.py", "patterns.py", "observation.py", "envs", "agents", "messaging",
    "runtime",
    "experiments/common/obstacles.py", "experiments/common/run_store.py",
)
"""The package sources a run executes (relative to the package): their digest is part of
a run's key, so editing the simulation or SelfEx invalidates saved runs, and editing the
tables, the figures or unrelated modules does not."""
TCP_CODE_PATHS = (*CODE_PATHS, "distributed")
"""The sources a run with faults (over tcp, :attr:`RunSpec.faults`) executes besides: its ``code``."""

TABLE = "table"
LONG = "long"
RUN_NAME = re.compile(r"-(table|long)-seed[0-9]+-[0-9a-f]{20}\.json$")
"""How the name of a run file (:func:`run_name`) ends."""


def run_name(label: str, length: str, seed: int, key: str) -> str:
    """The name of a run file, every study's: ``LABEL-LENGTH-seedSEED-KEY.json`` (``KEY``: :attr:`RunSpec.key`)."""
    return f"{label}-{length}-seed{seed}-{key}.json"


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
    faults: tuple[str, ...] = ()
    """Faults injected, each ``KIND:AGENT@INTERVAL`` (``kill:unit_4@10``,
    :func:`~selfex_marl.distributed.faults.parse_fault`): a run with any is played over tcp, one
    process per unit (:func:`~selfex_marl.distributed.process_pool.run_controller_tcp`), and keyed
    by them, so it is never reused as a run without them (its ``code``: :data:`TCP_CODE_PATHS`'s)."""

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
        """The run file's name under ``runs/`` (:func:`run_name`)."""
        return run_name(self.label, self.length, self.seed, self.key)

    def describe(self) -> dict[str, Any]:
        """Everything the result depends on, as JSON-ready values (the numeric libraries' versions too)."""
        return {
            "label": self.label, "controller": self.controller, "seed": self.seed,
            "intervals": self.intervals, "length": self.length,
            "physics": asdict(replace(self.physics, max_intervals=self.intervals)),
            "selfex": asdict(self.selfex) if self.selfex is not None else None,
            "pre_experiment": self.pre_experiment_key,
            "format": RECORD_FORMAT, "version": __version__, "code": self.code,
            "versions": versions(self.physics.engine),
            **({"forces": self.forces} if self.forces is not None else {}),
            **({"controller_code": self.controller_code} if self.controller_code else {}),
            **({"faults": list(self.faults), "transport": "tcp"} if self.faults else {}),
        }

    @property
    def key(self) -> str:
        """A digest of :meth:`describe`: equal keys, equal results."""
        blob = json.dumps(self.describe(), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:20]


def run_path(runs_dir: Path, spec: RunSpec) -> Path:
    """Where the run file of ``spec`` is under ``runs_dir``: every study's one naming (:func:`run_name`)."""
    return runs_dir / spec.file_name


def load_record(path: Path, key: str) -> dict[str, Any] | None:
    """The run file at ``path`` if it exists, parses, and holds ``key``; else None."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("key") != key:
        return None
    return record


def split_cached(specs: Iterable[RunSpec], runs_dir: Path) -> tuple[dict[str, dict[str, Any]], list[tuple[RunSpec, Path]]]:
    """The records of ``specs`` already under ``runs_dir`` (by file name, their key matching), and the
    specs still to run with the path each one's record goes to (:func:`run_all`'s list)."""
    records: dict[str, dict[str, Any]] = {}
    todo: list[tuple[RunSpec, Path]] = []
    for spec in specs:
        path = run_path(runs_dir, spec)
        record = load_record(path, spec.key)
        if record is None:
            todo.append((spec, path))
        else:
            records[path.name] = record
    return records, todo


def play_run(spec: RunSpec, cache_dir: str | None) -> dict[str, Any]:
    """Plays ``spec`` and returns its record (the caller writes it: on Ray this runs elsewhere).

    SelfEx repertoires come from the pre-experiment cache, which the parent filled before
    starting the workers (a worker on another machine computes the same one itself).
    """
    started = time.perf_counter()
    walls = WallContactObserver()
    physics = replace(spec.physics, max_intervals=spec.intervals)
    if spec.faults:  # over tcp, one process per unit: the environment kills the processes the faults hit
        from selfex_marl.distributed.faults import parse_fault
        from selfex_marl.distributed.process_pool import run_controller_tcp

        result = run_controller_tcp(spec.controller, physics, spec.seed, spec.options(cache_dir), observers=[walls],
                                    faults=[parse_fault(text) for text in spec.faults], log=LOG.info)
    else:
        result = run_episode(spec.controller, physics, spec.seed, options=spec.options(cache_dir), observers=[walls])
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


def prepare_out(out: Path, allow_version_mix: bool = False) -> Path:
    """Checks ``out`` can hold the results and was made with these versions; creates ``out/runs``.

    ``out/provenance.json`` records what made the folder's first run; a folder made with
    other versions of MuJoCo or numpy (or before versions were recorded, when it already
    holds runs) is refused, as its results would mix with these.

    Raises:
        OSError: ``out`` is a file or cannot be written.
        VersionMismatch: ``out`` was made with other versions (unless ``allow_version_mix``).
    """
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {str(out)!r} exists and is not a folder")
    ensure_writable(out / "summary.json", "--out")
    stamp = out / "provenance.json"
    runs = out / "runs"
    try:
        recorded = json.loads(stamp.read_text()).get("provenance")
    except FileNotFoundError:
        recorded = None if any(runs.glob("*.json")) else versions()
    except (OSError, ValueError, AttributeError):
        recorded = None
    check_versions(recorded, f"--out {str(out)!r}", allow_version_mix)
    runs.mkdir(exist_ok=True)
    ensure_writable(runs / ".probe.json", "--out")
    if not stamp.exists():
        write_json(stamp, {"provenance": provenance()})
    adopt_earlier_names(runs)
    return runs


def adopt_earlier_names(runs: Path) -> int:
    """Renames the run files of ``runs`` named as before the one naming to :func:`run_name`; returns how many.

    The studies named their run files five ways (``walls-LABEL-seedSEED-KEY.json``,
    ``LABEL-seedSEED-KEY.json``, ``LABEL-KEY.json``, ``fixed-mix-KEY.json``,
    ``LABEL-LENGTH-seedSEED.json``); a file holds its spec and key, so its name follows from
    it, and an earlier folder's runs are reused as they were. A file under its new name already
    (the same key: the same run) is dropped; one that is no run record is left as it is.
    Each file is read once: a renamed one has the new name's ending (:data:`RUN_NAME`).
    """
    renamed = 0
    for path in sorted(runs.glob("*.json")):
        if path.name.startswith(".") or RUN_NAME.search(path.name):
            continue
        try:
            record = json.loads(path.read_text())
            spec, key = record["spec"], record["key"]
            label, length, seed = spec["label"], spec["length"], spec["seed"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not (isinstance(label, str) and "/" not in label and length in (TABLE, LONG)
                and isinstance(seed, int) and isinstance(key, str) and re.fullmatch("[0-9a-f]{20}", key)):
            continue
        target = runs / run_name(label, length, seed, key)
        try:
            if target.exists():
                path.unlink()
            else:
                path.rename(target)
        except FileNotFoundError:  # another command renamed it first
            continue
        renamed += 1
    if renamed:
        LOG.info("%d run files in %s renamed to LABEL-LENGTH-seedSEED-KEY.json, the one naming", renamed, runs)
    return renamed


def remove_stale(runs: Path) -> None:
    """Removes the temporary files a worker stopped mid-write left (call it holding the folder's lock)."""
    for stale in runs.glob(".*.tmp"):
        stale.unlink(missing_ok=True)


def run_all(todo: list[tuple[RunSpec, Path]], executor: Executor, cache_dir: Path | None, done: int,
            total: int, label: str = "runs", progress: bool = True) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Runs ``todo`` on ``executor`` with a progress bar on stderr (``done`` of ``total`` already on
    disk; none when ``progress`` is False), every study's one way to play runs; returns records by
    file name, and errors.

    Raises:
        KeyboardInterrupt: after stopping the executor; every run finished before is on disk.
    """
    if not todo:
        return {}, []
    bar = tqdm(total=total, initial=done, desc=label, unit="run", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)

    def progress(spec: RunSpec, record: dict[str, Any] | None) -> None:
        if record is None:
            tqdm.write(f"run {spec.file_name} failed", file=sys.stderr)
        bar.update(1)

    try:
        records, errors = run_specs(executor, todo, cache_dir, progress)
    finally:
        bar.close()
    return {path.name: record for path, record in records.items()}, errors
