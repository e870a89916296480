"""The upper bound (``selfex upper-bound``): the best open-loop controller from Table 1's pieces, found offline.

How far is SelfEx from what the creature allows? A centralised search that sees the
whole creature and the simulator (everything SelfEx's units do not) looks for the
fixed controller with the largest avgΔS under ``EnC_tot <= 10`` (the cheapest
pattern's energy), with CMA-ES (the ``cma`` package):

* ``--mode columns`` (default): unit i plays Table 1's column i of one pattern, chosen
  per unit (5^10 mixes; the "pieces" SelfEx's first interval combines). CMA-ES searches
  one coordinate per unit, rounded to a pattern index (cma's ``integer_variables``).
* ``--mode forces``: every unit's P and N force is free, |m|_1 <= 1 per phase (a
  coordinate vector is scaled down to L1 norm 1 when above it, as the environment does),
  and a controller whose EnC_tot exceeds the budget is scaled down to it as a whole, so
  every candidate is feasible. The start (``--start``: the best column mix) is the
  first candidate run, so the result is never worse than it.

In ``columns`` mode a candidate over the budget is scored ``1 + (EnC_tot − 10)`` without
simulating it (its energy is known from its forces); a feasible candidate scores
``−avgΔS`` of one run of ``--intervals`` intervals, so every feasible candidate beats
every infeasible one. The
patterns are deterministic without perturbations, so one run (seed 0) scores a
candidate. Every run is a cached run file (``runs/``), so a search with the same
settings replays from disk: CMA-ES is seeded and its candidates then repeat.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.run_store import CODE_PATHS, load_record, run_specs, RunSpec
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import code_digest
from selfex_marl.agents.unit_agents import OPEN_LOOP
from selfex_marl.envs.creature import limit_l1
from selfex_marl.patterns import PATTERN_NAMES, pattern_actions

ENERGY_BUDGET = 10.0
"""EnC_tot per interval allowed: Type3's, the cheapest pattern (Table 1)."""
MODES = ("columns", "forces")
LABEL = "upper-bound"


def mix_forces(assignment: NDArray[np.integer], n_units: int) -> NDArray[np.float64]:
    """Forces (n, 2, 3) of the mix where unit i plays pattern ``assignment[i]``'s column for unit i."""
    tables = np.stack([pattern_actions(name, n_units) for name in PATTERN_NAMES])
    return tables[np.asarray(assignment), np.arange(n_units)]


def energy_of(forces: NDArray[np.float64]) -> float:
    """EnC_tot per interval of open-loop ``forces``: the L1 norms summed over units and phases."""
    return float(np.abs(limit_l1(np.array(forces, dtype=np.float64))).sum())


@dataclass(frozen=True)
class Candidate:
    """One point CMA-ES asked for, decoded."""

    forces: NDArray[np.float64]
    assignment: tuple[int, ...] | None
    """Pattern index per unit (``columns`` mode)."""

    @property
    def energy(self) -> float:
        return energy_of(self.forces)


def decode(x: NDArray[np.float64], mode: str, n_units: int) -> Candidate:
    """The controller of CMA-ES coordinates ``x``."""
    if mode == "columns":
        assignment = np.clip(np.rint(x), 0, len(PATTERN_NAMES) - 1).astype(int)
        return Candidate(mix_forces(assignment, n_units), tuple(int(a) for a in assignment))
    forces = limit_l1(np.array(x, dtype=np.float64).reshape(n_units, 2, 3))
    energy = energy_of(forces)
    return Candidate(forces * (ENERGY_BUDGET / energy) if energy > ENERGY_BUDGET else forces, None)


def _spec(candidate: Candidate, physics: CreatureConfig, intervals: int, code: str) -> RunSpec:
    forces = tuple(tuple(tuple(float(v) for v in phase) for phase in unit) for unit in np.round(candidate.forces, 12))
    return RunSpec(LABEL, OPEN_LOOP, 0, intervals, "table", physics, None, None, code, forces)


def search(
    physics: CreatureConfig, executor: Executor, runs_dir: Path, *, mode: str = "columns", evaluations: int = 120,
    intervals: int = 50, seed: int = 0, start: NDArray[np.float64] | None = None, cache_dir: Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Runs the CMA-ES search; returns the best feasible controller and how it was found.

    Args:
        physics: the creature (with perturbations off, one run scores a candidate).
        executor: where the runs go; a generation's feasible candidates run in parallel.
        runs_dir: run files, reused when their key matches.
        mode: ``"columns"`` or ``"forces"``.
        evaluations: simulated runs at most (infeasible or repeated candidates are free).
        start: ``forces`` mode: the (n, 2, 3) start (default: all units Type3), run first.
        seed: seeds CMA-ES.

    Raises:
        ValueError: a bad mode or budget; RuntimeError: no feasible candidate was found.
    """
    import cma

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if evaluations < 1 or intervals < 1:
        raise ValueError(f"evaluations and intervals must be >= 1, got {evaluations}, {intervals}")
    n = physics.n_units
    worst = 1.0 + 2.0 * n  # above every score: 1 + (EnC_tot − 10) < 1 + 2n
    physics = replace(physics, max_intervals=intervals)
    code = code_digest(CODE_PATHS)
    cheapest = PATTERN_NAMES.index("Type3")
    if mode == "columns":
        x0, sigma0 = np.full(n, float(cheapest)), 1.5
        options = {"bounds": [-0.49, len(PATTERN_NAMES) - 0.51], "integer_variables": list(range(n))}
    else:
        x0 = (start if start is not None else mix_forces(np.full(n, cheapest), n)).reshape(-1)
        sigma0, options = 0.2, {}  # no box: decode's L1 limit bounds each phase (a box would move the start)
    es = cma.CMAEvolutionStrategy(x0, sigma0, {**options, "seed": seed + 1, "verbose": -9})
    if mode == "forces":
        es.inject([x0], force=True)  # the start is run first: the search can only improve on it
    scores: dict[tuple, tuple[float, dict[str, Any] | None]] = {}
    simulated, history, errors = 0, [], []
    bar = tqdm(total=evaluations, desc=f"upper bound ({mode})", unit="run", file=sys.stderr, disable=not progress)
    try:
        while simulated < evaluations and not es.stop():
            xs = es.ask()
            candidates = [decode(x, mode, n) for x in xs]
            todo = {}
            for c in candidates:
                key = _key(c)
                if key in scores or key in todo:
                    continue
                if c.energy > ENERGY_BUDGET + 1e-9:
                    scores[key] = (1.0 + c.energy - ENERGY_BUDGET, None)
                elif simulated < evaluations:
                    spec = _spec(c, physics, intervals, code)
                    path = runs_dir / f"{LABEL}-{spec.key}.json"
                    todo[key] = (spec, path, load_record(path, spec.key))
                    simulated += 1
            missing = [(spec, path) for spec, path, record in todo.values() if record is None]
            records, failed = run_specs(executor, missing, cache_dir)
            errors += failed
            for key, (spec, path, record) in todo.items():
                record = record or records.get(path)
                ok = record is not None and not (record["result"]["failure"] or record["result"]["physics_error"])
                scores[key] = (-record["result"]["avg_delta_s"], record) if ok else (math.inf, None)
                bar.update(1)
            # a candidate past the run budget, or whose run failed, scores as the worst infeasible one
            es.tell(xs, [min(scores.get(_key(c), (worst, None))[0], worst) for c in candidates])
            best = min(scores.values(), key=lambda item: item[0])
            history.append({"simulated": simulated, "best_avg_delta_s": -best[0] if best[1] else None})
    finally:
        bar.close()
    feasible = [(score, record) for score, record in scores.values() if record is not None]
    if not feasible:
        raise RuntimeError(f"upper bound: no feasible candidate in {simulated} runs ({len(errors)} errors)")
    score, record = min(feasible, key=lambda item: (item[0], item[1]["key"]))
    forces = np.array(record["spec"]["forces"])
    assignment = _assignment(forces)
    return {
        "mode": mode, "evaluations": simulated, "intervals": intervals, "seed": seed,
        "energy_budget": ENERGY_BUDGET, "errors": errors,
        "best": {
            "energy": record["result"]["energy"], "avg_delta_s": record["result"]["avg_delta_s"],
            "assignment": [PATTERN_NAMES[a] for a in assignment] if assignment is not None else None,
            "forces": forces.tolist(), "run": f"{LABEL}-{record['key']}.json", "key": record["key"],
        },
        "history": history,
    }


def read_best(path: Path, n_units: int, what: str) -> dict[str, Any]:
    """The ``best`` of an ``upper_bound.json`` (what :func:`search` wrote), checked.

    Returns:
        ``{"energy", "avg_delta_s", "assignment", "forces"}``, ``forces`` an (n_units, 2, 3)
        float array.

    Raises:
        ValueError: the file cannot be read, is not JSON, or its ``best`` lacks a finite
            energy or avgΔS, an assignment of pattern names (or null), or finite forces of
            shape (n_units, 2, 3); the message starts with ``what`` (the option) and the path.
    """
    where = f"{what} {str(path)!r}"
    try:
        best = json.loads(Path(path).read_text())["best"]
        values = {key: best[key] for key in ("energy", "avg_delta_s", "assignment", "forces")}
    except OSError as exc:
        raise ValueError(f"{where} cannot be read: {exc.strerror or exc}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{where} is not JSON: {exc}") from None
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{where} is not an upper_bound.json of selfex upper-bound: no {exc} in its 'best'") from None
    for key in ("energy", "avg_delta_s"):
        value = values[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}: best {key} must be a finite number, got {value!r}")
    assignment = values["assignment"]
    if assignment is not None and (not isinstance(assignment, list) or len(assignment) != n_units
                                   or any(name not in PATTERN_NAMES for name in assignment)):
        raise ValueError(f"{where}: best assignment must be null or {n_units} names of {list(PATTERN_NAMES)}, "
                         f"got {assignment!r}")
    try:
        forces = np.array(values["forces"], dtype=np.float64)
    except (ValueError, TypeError):
        forces = None
    if forces is None or forces.shape != (n_units, 2, 3) or not np.isfinite(forces).all():
        raise ValueError(f"{where}: best forces must be {n_units} units x 2 phases x 3 finite numbers "
                         f"(this creature has {n_units} units), got {values['forces']!r}"[:400])
    return {**values, "forces": forces}


def _key(candidate: Candidate) -> tuple:
    """Candidates with equal forces are one (two patterns can share a column)."""
    return tuple(np.round(candidate.forces, 12).reshape(-1).tolist())


def _assignment(forces: NDArray[np.float64]) -> list[int] | None:
    """The pattern per unit whose column these forces are, or None if they are not a mix."""
    n = len(forces)
    tables = np.stack([pattern_actions(name, n) for name in PATTERN_NAMES])
    out = []
    for unit in range(n):
        matches = [p for p in range(len(PATTERN_NAMES)) if np.array_equal(tables[p, unit], forces[unit])]
        if not matches:
            return None
        out.append(matches[0])
    return out
