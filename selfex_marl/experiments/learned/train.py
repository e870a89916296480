"""Training the learned modular controller (``selfex train --method cma``), and measuring it.

Neuroevolution of the one network every cube runs (:mod:`selfex_marl.agents.learned`):
CMA-ES (the ``cma`` package, separable: a diagonal covariance, for a few hundred
weights) searches the flat weight vector; each candidate is run for ``episodes``
episodes of ``intervals`` intervals from jittered starts (``reset_noise_scale``), on the
shared executor (``--workers K``, ``--ray [ADDRESS]``), and scored by

    score = mean over episodes of  [ net travel − λ · max(0, EnC_tot / n − e₀) ]

where *net travel* is the straight-line distance of the creature's centre of mass from
start to end per interval (cube edges; ``--objective avg_delta_s`` uses avgΔS instead),
``EnC_tot / n`` the energy per cube and interval, ``e₀ = 1`` the cheapest pattern's
(Type3: EnC_tot 10 on 10 cubes) and ``λ = 1``: a penalty steep enough that no plausible
gain in travel (a few tenths of an edge) pays for a whole unit of energy over the
budget, so it acts as a constraint. The training seeds are 1000, 1001, ...: none of the
seeds the evaluations use.

A checkpoint (``checkpoint.pkl``: the CMA-ES state, numpy's random state cma draws from,
the history and the best candidate) is written after every generation, so Ctrl-C loses
at most the generation under way and the same command resumes where it stopped (a
larger ``--generations`` goes on from there). The policy file carries its provenance:
versions, the settings, the objective, generations and seeds.
"""

from __future__ import annotations

import math
import os
import pickle
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from selfex_marl.agents.learned import Policy, save_policy
from selfex_marl.config import CreatureConfig
from selfex_marl.envs.frames import ground_xz
from selfex_marl.experiments.common.tables import centre_travel
from selfex_marl.provenance import provenance
from selfex_marl.runtime.executor import Executor
from selfex_marl.runtime.runner import run_episode

ENERGY_PER_UNIT = 1.0
"""e₀: energy per cube and interval allowed, the cheapest pattern's (Type3: EnC_tot 10 on 10 cubes)."""
PENALTY = 1.0
"""λ: score lost per unit of energy per cube and interval over e₀."""
FAILED = -10.0
"""The score of a candidate whose run failed (a physics blow-up)."""
TRAINING_SEEDS = 1000
"""The first training seed; evaluations use seeds below it."""
OBJECTIVES = ("net_travel", "avg_delta_s")


@dataclass(frozen=True)
class TrainSettings:
    """What ``selfex train --method cma`` was asked for (the checkpoint must match it to resume)."""

    hidden: int = 4
    width: int = 4
    popsize: int = 10
    episodes: int = 2
    intervals: int = 20
    sigma: float = 0.15
    seed: int = 0
    start_noise: float = 1.0
    objective: str = "net_travel"


def measure_run(controller: str, options: Mapping[str, Any], physics: CreatureConfig, seed: int) -> dict[str, Any]:
    """One in-process episode: its EnC_tot, avgΔS and net travel per interval, and its failure."""
    result = run_episode(controller, physics, seed, options=dict(options))
    summary = result.metrics.summary()
    intervals = result.metrics.intervals
    travel = centre_travel(ground_xz(np.stack(result.positions)), intervals, physics.cube_edge)
    return {"seed": seed, "n_units": physics.n_units, "intervals": intervals, "energy": summary["energy"],
            "avg_delta_s": summary["avg_delta_s"], "net_travel": travel,
            "failed": bool(result.failure or result.metrics.physics_error)}


def evaluate_candidate(weights: list[float], settings: TrainSettings, physics: CreatureConfig) -> list[dict[str, Any]]:
    """The training episodes of one candidate (an executor task)."""
    options = {"hidden": settings.hidden, "width": settings.width, "weights": weights}
    return [measure_run("learned", options, physics, TRAINING_SEEDS + k) for k in range(settings.episodes)]


def score(runs: Sequence[Mapping[str, Any]], objective: str) -> float:
    """The training score of a candidate's runs (module docstring); higher is better."""
    values = []
    for run in runs:
        if run["failed"] or not math.isfinite(run[objective]):
            return FAILED
        over = max(0.0, run["energy"] / run["n_units"] - ENERGY_PER_UNIT)
        values.append(run[objective] - PENALTY * over)
    return float(np.mean(values))


def train(physics: CreatureConfig, settings: TrainSettings, generations: int, executor: Executor, out: Path,
          progress: bool = True, on_generation: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Runs (or resumes, from ``out/checkpoint.pkl``) CMA-ES to ``generations`` generations; writes
    ``out/policy.npz`` and returns the training record (settings, history, best).

    Raises:
        ValueError: a bad setting, or a checkpoint made with other settings or another creature.
    """
    import cma

    if settings.objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {settings.objective!r}")
    if min(settings.popsize, settings.episodes, settings.intervals, settings.hidden, generations) < 1:
        raise ValueError("popsize, episodes, intervals, hidden and generations must be >= 1")
    physics = replace(physics, max_intervals=settings.intervals, reset_noise_scale=settings.start_noise)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.pkl"
    state = _resume(checkpoint, settings, physics)
    if state is None:
        size = Policy.size(settings.hidden, settings.width)
        x0 = np.random.default_rng(settings.seed).normal(0.0, 0.1, size)
        es = cma.CMAEvolutionStrategy(x0, settings.sigma, {"popsize": settings.popsize, "seed": settings.seed + 1,
                                                           "CMA_diagonal": True, "verbose": -9})
        state = {"settings": asdict(settings), "physics": asdict(physics), "generation": 0, "history": [],
                 "best": None, "es": es, "numpy_random": np.random.get_state()}
    else:
        np.random.set_state(state["numpy_random"])
    es = state["es"]
    bar = tqdm(total=generations, initial=min(state["generation"], generations), desc="train (cma)",
               unit="gen", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    try:
        while state["generation"] < generations:
            xs = es.ask()
            futures = [executor.submit(evaluate_candidate, x.tolist(), settings, physics) for x in xs]
            runs = [f.result() for f in futures]
            scores = [score(r, settings.objective) for r in runs]
            es.tell(xs, [-s for s in scores])
            top = int(np.argmax(scores))
            if state["best"] is None or scores[top] > state["best"]["score"]:
                state["best"] = {"score": scores[top], "generation": state["generation"] + 1,
                                 "weights": xs[top].tolist(), "runs": runs[top]}
            row = {"generation": state["generation"] + 1, "episodes": len(xs) * settings.episodes,
                   "best_score": scores[top], "mean_score": float(np.mean(scores)),
                   "best_so_far": state["best"]["score"],
                   **{f"best_{k}": float(np.mean([r[k] for r in runs[top]])) for k in
                      ("energy", "avg_delta_s", "net_travel")}}
            state["history"].append(row)
            state["generation"] += 1
            state["numpy_random"] = np.random.get_state()
            _write_checkpoint(checkpoint, state)
            bar.update(1)
            bar.set_postfix(best=f"{state['best']['score']:.3f}")
            if on_generation is not None:
                on_generation(row)
    finally:
        bar.close()
    return finish(out, state, physics)


def finish(out: Path, state: dict[str, Any], physics: CreatureConfig) -> dict[str, Any]:
    """Writes the best candidate as ``out/policy.npz`` (with its provenance); returns the training record."""
    settings = TrainSettings(**state["settings"])
    record = {
        "method": "cma (separable CMA-ES, the cma package)",
        "settings": state["settings"], "generations": state["generation"],
        "objective": {"measure": settings.objective, "energy_per_unit": ENERGY_PER_UNIT, "penalty": PENALTY,
                      "formula": f"mean over episodes of {settings.objective} - {PENALTY:g} * "
                                 f"max(0, EnC_tot / n_units - {ENERGY_PER_UNIT:g})"},
        "training_seeds": list(range(TRAINING_SEEDS, TRAINING_SEEDS + settings.episodes)),
        "cma_seed": settings.seed + 1, "episodes_run": sum(r["episodes"] for r in state["history"]),
        "best": {k: v for k, v in state["best"].items() if k != "weights"},
        "history": state["history"],
    }
    policy = Policy.from_flat(state["best"]["weights"], settings.hidden, settings.width)
    save_policy(out / "policy.npz", policy, {**record, "provenance": provenance(physics, settings)})
    return record


def _write_checkpoint(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(state))
    os.replace(tmp, path)


def _resume(path: Path, settings: TrainSettings, physics: CreatureConfig) -> dict[str, Any] | None:
    if not path.exists():
        return None
    state = pickle.loads(path.read_bytes())
    if state["settings"] != asdict(settings) or state["physics"] != asdict(physics):
        changed = sorted(k for k in asdict(settings) if state["settings"].get(k) != asdict(settings)[k])
        raise ValueError(f"{path} was made with other settings ({', '.join(changed) or 'the creature'}); "
                         "train into another --out, or delete the checkpoint to start again")
    return state
