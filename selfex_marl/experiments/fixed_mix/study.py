"""The best fixed mix found (``selfex fixed-mix``): an open-loop controller of Table 1's pieces, searched offline.

How far is SelfEx from what the creature allows? A centralised search that sees the
whole creature and the simulator (everything SelfEx's units do not) looks for the
fixed controller with the largest mean avgΔS (``objective="net_travel"``: net travel)
under ``EnC_tot <= 10`` (the cheapest pattern's energy), with CMA-ES (the ``cma``
package). It is the best mix this search found, not a bound: CMA-ES tries a few hundred
of the 5^10 mixes, open-loop, on a few starts.

* ``mode="columns"`` (default): unit i plays Table 1's column i of one pattern, chosen
  per unit (the "pieces" SelfEx's first interval combines). CMA-ES searches one
  coordinate per unit, rounded to a pattern index (cma's ``integer_variables``).
* ``mode="forces"``: every unit's P and N force is free, |m|_1 <= 1 per phase (a
  coordinate vector is scaled down to L1 norm 1 when above it, as the environment does),
  and a controller whose EnC_tot exceeds the budget is scaled down to it as a whole, so
  every candidate is feasible.

In either mode a ``start`` (e.g. the best mix of an earlier search) is CMA-ES's first mean
and the first candidate run, so the result is never worse than it; without one the search
starts from every unit playing Type3.

**Scoring.** An evaluation plays a candidate from every start of ``starts`` (seeds drawn
at ``start_noise``, the physics' ``reset_noise_scale``, as ``selfex reproduce``'s rows;
default seeds 100-104, apart from reproduce's seeds 0..R-1, so Table 2 plays the mix on
starts it was not searched on); its score is the mean over the starts. At
``reset_noise_scale=0`` (and no perturbations) every seed is the plain start, so one run
scores a candidate. A candidate over the energy budget is not simulated (its energy is
known from its forces) and scores below every feasible one; it is not counted as an
evaluation.

**Stopping** (:func:`~selfex_marl.experiments.common.statistics.stalled`, the searches' one
stall rule). After each CMA-ES generation, once ``min_evaluations``
candidates were evaluated (default 100, so that the last quarter holds at least 25
evaluations, about six generations at this dimension): with ``best(k)`` the best feasible mean after ``k``
evaluations and ``n`` evaluated so far, the search stops when
``best(n) − best(n − ceil(n/4)) <= SE``, the improvement over the last quarter of the
evaluations no larger than the noise, ``SE`` being the standard error of the best
candidate's mean over the starts (sample σ, ddof = 1, over √starts; 0 with one start).
``evaluations`` is the most it runs.

Every run is a cached run file (``runs/``), so a search with the same settings replays
from disk: CMA-ES is seeded and its candidates then repeat.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from selfex_marl.agents.unit_agents import OPEN_LOOP
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import limit_l1
from selfex_marl.experiments.common.figures import plot_convergence
from selfex_marl.experiments.common.rows import varied
from selfex_marl.experiments.common.run_store import CODE_PATHS, RunSpec, load_record, run_path, run_specs
from selfex_marl.experiments.common.starts import StartNoise, check_seeds
from selfex_marl.experiments.common.statistics import improvement_over_last_quarter, stalled, standard_error
from selfex_marl.experiments.common.tables import net_travel
from selfex_marl.patterns import PATTERN_NAMES, pattern_actions
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.io import code_digest, write_result, write_with_sidecar

ENERGY_BUDGET = 10.0
"""EnC_tot per interval allowed: Type3's, the cheapest pattern (Table 1)."""
MODES = ("columns", "forces")
OBJECTIVES = ("avg_delta_s", "net_travel")
"""What the search maximises (the mean over the starts); the other is reported beside it."""
DEFAULT_STARTS = tuple(range(100, 105))
MIN_EVALUATIONS = 100
LABEL = "fixed-mix"
FILE = "fixed_mix.json"
STALL_RULE = ("stop after a generation, once min_evaluations were evaluated, when best(n) - best(n - ceil(n/4)) "
              "<= the standard error over the starts of the best candidate's mean")
CONVERGENCE_FIELDS = ("evaluation", "generation", "value", "best", "best_se", "best_avg_delta_s",
                      "best_net_travel", "best_energy")


@dataclass(frozen=True)
class Settings(StartNoise):
    """What ``selfex fixed-mix`` searches: its options (each field's docstring, first paragraph, is its
    ``--help``); the starts' jitter is ``start_noise`` (:class:`~selfex_marl.experiments.common.starts.StartNoise`).

    Raises:
        ValueError: naming the first setting out of range, or ``min_evaluations`` above ``evaluations``.
    """

    mode: str = "columns"
    """What each unit's controller is."""
    objective: str = "avg_delta_s"
    """What is maximised, as a mean over the starts (the other is reported beside it)."""
    starts: tuple[int, ...] = DEFAULT_STARTS
    """The seeds of the starts every candidate plays from, e.g. 100-104 or 0,3,7."""
    evaluations: int = 300
    """Candidates evaluated at most (each from every start); it stops sooner when it stalls.

    Infeasible or repeated candidates are free."""
    min_evaluations: int = MIN_EVALUATIONS
    """Candidates evaluated before the stopping rule is checked."""
    intervals: int = 50
    """Intervals per run."""
    seed: int = 0
    """Seeds CMA-ES."""
    cache_dir: Path | None = None
    """The pre-experiment's cache folder (None: the default; ``--cache-dir``, as every command's)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mode not in MODES:
            raise ValueError(f"--mode must be one of {MODES}, got {self.mode!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"--objective must be one of {OBJECTIVES}, got {self.objective!r}")
        check_seeds("--starts", self.starts)
        for name, low in (("evaluations", 1), ("min_evaluations", 0), ("intervals", 1), ("seed", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"--{name.replace('_', '-')} must be an int >= {low}, got {value!r}")
        self.relations()

    def relations(self) -> None:
        """Refuses more ``min_evaluations`` than ``evaluations``."""
        if self.min_evaluations > self.evaluations:
            raise ValueError(f"--min-evaluations ({self.min_evaluations}) must be <= --evaluations "
                             f"({self.evaluations})")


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


def measure(records: Sequence[dict[str, Any]], edge: float) -> dict[str, Any]:
    """One candidate's runs (one per start): EnC_tot, and per start, mean and standard error of
    avgΔS and net travel (cube edges per interval)."""
    per_start = {"avg_delta_s": [float(r["result"]["avg_delta_s"]) / edge for r in records],
                 "net_travel": [net_travel(r, edge) for r in records]}
    out: dict[str, Any] = {"energy": float(np.mean([r["result"]["energy"] for r in records]))}
    for name, values in per_start.items():
        out.update({name: float(np.mean(values)), f"{name}_se": standard_error(values)})
    return {**out, "per_start": per_start}


def _specs(candidate: Candidate, physics: CreatureConfig, intervals: int, code: str,
           starts: Sequence[int]) -> list[RunSpec]:
    forces = tuple(tuple(tuple(float(v) for v in phase) for phase in unit) for unit in np.round(candidate.forces, 12))
    return [RunSpec(LABEL, OPEN_LOOP, seed, intervals, "table", physics, None, None, code, forces) for seed in starts]


def search(
    physics: CreatureConfig, executor: Executor, runs_dir: Path, settings: Settings = Settings(), *,
    start: NDArray[np.float64] | None = None, progress: bool = True,
) -> dict[str, Any]:
    """Runs the CMA-ES search until it stalls; returns the best feasible mix, its convergence and why it stopped.

    Args:
        physics: the creature; it starts as ``settings.start_noise`` says (:meth:`Settings.on`).
        executor: where the runs go; a generation's feasible candidates run in parallel, every start at once.
        runs_dir: run files, reused when their key matches.
        settings: what is searched, how long, from which starts.
        start: the (n, 2, 3) forces to start from and run first (default: all units Type3); in
            ``columns`` mode a mix of Table 1's columns.

    Raises:
        ValueError: a ``columns`` start that is no mix;
        RuntimeError: no feasible candidate was found.
    """
    import cma

    mode, objective, intervals = settings.mode, settings.objective, settings.intervals
    evaluations, min_evaluations, cache_dir = settings.evaluations, settings.min_evaluations, settings.cache_dir
    physics = settings.on(physics)
    starts = settings.starts if varied(physics) else settings.starts[:1]  # every seed is the plain start: one run
    n, edge = physics.n_units, physics.cube_edge
    worst = 1.0 + 2.0 * n  # above every score: 1 + (EnC_tot − 10) < 1 + 2n
    physics = replace(physics, max_intervals=intervals)
    code = code_digest(CODE_PATHS)
    cheapest = PATTERN_NAMES.index("Type3")
    if start is None:
        start = mix_forces(np.full(n, cheapest), n)
    if mode == "columns":
        assignment = _assignment(start)
        if assignment is None:
            raise ValueError("the start is not a mix of Table 1's columns (free forces need mode 'forces')")
        x0, sigma0 = np.array(assignment, dtype=float), 1.5
        options = {"bounds": [-0.49, len(PATTERN_NAMES) - 0.51], "integer_variables": list(range(n))}
    else:
        x0 = np.asarray(start, dtype=float).reshape(-1)
        sigma0, options = 0.2, {}  # no box: decode's L1 limit bounds each phase (a box would move the start)
    es = cma.CMAEvolutionStrategy(x0, sigma0, {**options, "seed": settings.seed + 1, "verbose": -9})
    es.inject([x0], force=True)  # the start is run first: the search can only improve on it
    scores: dict[tuple, float] = {}
    best: dict[str, Any] | None = None
    curve: list[dict[str, Any]] = []
    errors: list[str] = []
    generation, reason = 0, "max evaluations"
    bar = tqdm(total=evaluations * len(starts), desc=f"fixed mix ({mode})", unit="run", file=sys.stderr,
               disable=not progress)
    try:
        while len(curve) < evaluations:
            if es.stop():
                reason = f"CMA-ES stopped: {dict(es.stop())}"
                break
            generation += 1
            xs = es.ask()
            candidates = [decode(x, mode, n) for x in xs]
            todo: dict[tuple, tuple[Candidate, list]] = {}
            for c in candidates:
                key = _key(c)
                if key in scores or key in todo:
                    continue
                if c.energy > ENERGY_BUDGET + 1e-9:
                    scores[key] = 1.0 + c.energy - ENERGY_BUDGET
                elif len(curve) + len(todo) < evaluations:
                    todo[key] = (c, [(spec, run_path(runs_dir, spec)) for spec in
                                     _specs(c, physics, intervals, code, starts)])
            cached = {path: load_record(path, spec.key) for _, runs in todo.values() for spec, path in runs}
            bar.update(sum(record is not None for record in cached.values()))
            missing = [(spec, path) for _, runs in todo.values() for spec, path in runs if cached[path] is None]
            records, failed = run_specs(executor, missing, cache_dir, lambda *_: bar.update(1))
            errors += failed
            for key, (candidate, runs) in todo.items():  # in the order CMA-ES asked for them
                found = [cached[path] or records.get(path) for _, path in runs]
                ok = all(r is not None and not (r["result"]["failure"] or r["result"]["physics_error"]) for r in found)
                scored = measure(found, edge) if ok else None
                # a candidate whose run failed scores as the worst infeasible one
                scores[key] = -scored[objective] if scored else worst
                if scored and (best is None or scored[objective] > best[objective]):
                    best = {**scored, "forces": candidate.forces, "evaluation": len(curve) + 1,
                            "runs": [path.name for _, path in runs]}
                curve.append({
                    "evaluation": len(curve) + 1, "generation": generation,
                    "value": scored[objective] if scored else None,
                    **({"best": best[objective], "best_se": best[f"{objective}_se"],
                        "best_avg_delta_s": best["avg_delta_s"], "best_net_travel": best["net_travel"],
                        "best_energy": best["energy"]} if best else dict.fromkeys(CONVERGENCE_FIELDS[3:])),
                })
            es.tell(xs, [min(scores.get(_key(c), worst), worst) for c in candidates])
            if best is not None and stalled(_best_values(curve), best[f"{objective}_se"], min_evaluations):
                reason = "stalled"
                break
    finally:
        bar.close()
    if best is None:
        raise RuntimeError(f"fixed mix: no feasible candidate in {len(curve)} evaluations ({len(errors)} errors)")
    assignment = _assignment(best["forces"])
    return {
        "mode": mode, "objective": objective, "starts": list(starts), "start_noise": physics.reset_noise_scale,
        "intervals": intervals, "seed": settings.seed, "energy_budget": ENERGY_BUDGET,
        "evaluations": len(curve), "max_evaluations": evaluations, "min_evaluations": min_evaluations,
        "generations": generation, "errors": errors,
        "stop": {"reason": reason, "rule": STALL_RULE,
                 "improvement_over_last_quarter": improvement_over_last_quarter(_best_values(curve)),
                 "noise": best[f"{objective}_se"]},
        "best": {
            **{k: best[k] for k in ("energy", "avg_delta_s", "avg_delta_s_se", "net_travel", "net_travel_se",
                                    "per_start", "evaluation", "runs")},
            "assignment": [PATTERN_NAMES[a] for a in assignment] if assignment is not None else None,
            "forces": best["forces"].tolist(),
        },
        "convergence": curve,
    }


def _best_values(curve: Sequence[dict[str, Any]]) -> list[float]:
    return [-math.inf if point["best"] is None else point["best"] for point in curve]


def convergence_csv(result: dict[str, Any]) -> str:
    """The convergence curve of a :func:`search` result as CSV, one row per evaluation."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CONVERGENCE_FIELDS, lineterminator="\n")
    writer.writeheader()
    for point in result["convergence"]:
        writer.writerow({k: "" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)
                         for k, v in point.items()})
    return buffer.getvalue()


def write_outputs(out: Path, result: dict[str, Any], physics: CreatureConfig) -> list[Path]:
    """Writes ``fixed_mix.json``, ``convergence.csv`` (with its provenance sidecar) and
    ``convergence.png`` under ``out``; returns their paths."""
    paths = [out / FILE, out / "convergence.csv", out / "convergence.png"]
    write_result(paths[0], result, physics)
    write_with_sidecar(paths[1], convergence_csv(result), physics)
    plot_convergence(paths[2], result)
    return paths


def read_best(path: Path, n_units: int, what: str) -> dict[str, Any]:
    """The ``best`` of a ``fixed_mix.json`` (what :func:`search` wrote, or an earlier
    ``upper_bound.json``), checked.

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
        raise ValueError(f"{where} is not a {FILE} of selfex fixed-mix: no {exc} in its 'best'") from None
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
