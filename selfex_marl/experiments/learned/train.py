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
budget, so it acts as a constraint. With ``energy_budget`` (the default, 1 = ``e₀``) the
policy cannot spend more than its budget at all, by construction (each cube scales its
force down to what is left of its interval's budget: :mod:`selfex_marl.agents.learned`),
so the penalty is never paid and EnC_tot ≤ n·e₀ holds on every horizon, not only the
training's. The training seeds are 1000, 1001, ...: none of the seeds the evaluations use.
The population is CMA-ES's own for the dimension (``4 + ⌊3 ln N⌋``) unless ``popsize`` says.

A checkpoint (``checkpoint.npz``: data only, read with ``allow_pickle=False``) is written
after every generation, so Ctrl-C loses at most the generation under way and the same
command resumes where it stopped (a larger ``--generations`` goes on from there). It
holds each generation's scores and numpy's random state before it (cma draws from
numpy's global generator), a digest of the candidates each generation asked for, the
curve and the best candidate's runs; a resume rebuilds CMA-ES by replaying its asks and
tells on a fresh object, so it continues bit for bit as an uninterrupted run, and a file
that does not replay to its own digests and scores is refused. The checkpoint and the
policy file carry their provenance (the policy's also the settings, the objective,
generations and seeds), and a checkpoint made with other versions of MuJoCo or numpy (or
none recorded) is not resumed unless mixing is allowed: its scores would not be this
machine's.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from selfex_marl.agents.learned import MAX_WIDTH, Policy, save_policy
from selfex_marl.energy import check_budget
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.common.starts import StartNoise
from selfex_marl.provenance import check_versions, provenance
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
CHECKPOINT = "checkpoint.npz"
"""The checkpoint's name in the output folder."""
OLD_CHECKPOINT = "checkpoint.pkl"
"""The pickle checkpoint of earlier versions: refused, never loaded."""
CHECKPOINT_FORMAT = "selfex-cma-checkpoint/1"
MT_STATE = 624
"""The length of MT19937's key, numpy's legacy global generator."""


class CheckpointError(ValueError):
    """A checkpoint refused: unreadable, tampered, of the old format or of other settings."""


def default_popsize(dimension: int) -> int:
    """CMA-ES's own population size for ``dimension`` weights, ``4 + ⌊3 ln N⌋`` (Hansen's default)."""
    return 4 + int(3 * math.log(dimension))


@dataclass(frozen=True)
class TrainSettings(StartNoise):
    """What ``selfex train --method cma`` was asked for: its options (each field's docstring, first
    paragraph, is its ``--help``; ``start_noise``, the starts' jitter, is :class:`StartNoise`'s); the
    checkpoint must match them to resume.

    Raises:
        ValueError: naming the first setting out of range.
    """

    hidden: int = 4
    """Hidden tanh units of the network."""
    width: int = 4
    """Floats per message (0: a policy that never talks)."""
    popsize: int | None = None
    """Candidates per generation (none given: CMA-ES's own for the dimension, 4 + ⌊3 ln N⌋)."""
    episodes: int = 3
    """Episodes per candidate (jittered starts, training seeds 1000, 1001, ...)."""
    intervals: int = 50
    """Intervals per episode (Table 2's 50)."""
    sigma: float = 0.15
    """CMA-ES's initial step size."""
    seed: int = 0
    """Seeds the initial weights and CMA-ES."""
    objective: str = "net_travel"
    """What the score rewards (net_travel or avg_delta_s), over the energy penalty."""
    energy_budget: float | None = ENERGY_PER_UNIT
    """Energy per cube and interval the policy can never exceed, by construction ('none': only the penalty holds it).

    Each cube scales its force down to what is left of its interval's budget
    (:func:`selfex_marl.energy.within_budget`); the default, 1, is the cheapest
    pattern's (Type3's EnC_tot 10 on 10 cubes), so EnC_tot ≤ n_units on every horizon."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.start_noise is None:
            raise ValueError("--start-noise must be a number in [0, 1], got None (a training draws its own starts)")
        for name in ("hidden", "episodes", "intervals"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"--{name} must be an int >= 1, got {value!r}")
        if self.popsize is not None and (isinstance(self.popsize, bool) or not isinstance(self.popsize, int)
                                         or self.popsize < 2):
            raise ValueError(f"--popsize must be an int >= 2 (CMA-ES needs two candidates), got {self.popsize!r}")
        if isinstance(self.width, bool) or not isinstance(self.width, int) or not 0 <= self.width <= MAX_WIDTH:
            raise ValueError(f"--width must be an int in 0..{MAX_WIDTH}, got {self.width!r}")
        if not (isinstance(self.sigma, (int, float)) and math.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"--sigma must be a finite number > 0, got {self.sigma!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"--seed must be an int >= 0, got {self.seed!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"--objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        try:
            check_budget(self.energy_budget)
        except ValueError as exc:
            raise ValueError(f"--energy-budget: {exc}") from None

    @property
    def population(self) -> int:
        """Candidates per generation: ``popsize``, or CMA-ES's own for the policy's size."""
        return self.popsize or default_popsize(Policy.size(self.hidden, self.width))

    def options(self, weights: Sequence[float]) -> dict[str, Any]:
        """The ``learned`` controller's options for a candidate's ``weights``."""
        budget = {} if self.energy_budget is None else {"budget": float(self.energy_budget)}
        return {"hidden": self.hidden, "width": self.width, "weights": list(weights), **budget}


def measure_run(controller: str, options: Mapping[str, Any], physics: CreatureConfig, seed: int) -> dict[str, Any]:
    """One in-process episode: its EnC_tot, avgΔS and net travel per interval, and its failure."""
    result = run_episode(controller, physics, seed, options=dict(options))
    summary = result.metrics.summary()
    return {"seed": seed, "n_units": physics.n_units, "intervals": result.metrics.intervals,
            "energy": summary["energy"], "avg_delta_s": summary["avg_delta_s"], "net_travel": result.net_travel,
            "failed": bool(result.failure or result.metrics.physics_error)}


def evaluate_candidate(weights: list[float], settings: TrainSettings, physics: CreatureConfig) -> list[dict[str, Any]]:
    """The training episodes of one candidate (an executor task)."""
    options = settings.options(weights)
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
          progress: bool = True, on_generation: Callable[[dict[str, Any]], None] | None = None,
          allow_version_mix: bool = False) -> dict[str, Any]:
    """Runs (or resumes, from ``out/checkpoint.npz``) CMA-ES to ``generations`` generations; writes
    ``out/policy.npz`` and returns the training record (settings, history, best).

    Raises:
        ValueError: a bad setting.
        CheckpointError: a checkpoint made with other settings or another creature, unreadable,
            tampered, or of the old pickle format (nothing in ``out`` is changed then).
        VersionMismatch: a checkpoint made with other numeric versions, or none recorded
            (unless ``allow_version_mix``; nothing in ``out`` is changed then).
    """
    if generations < 1:
        raise ValueError(f"generations must be >= 1, got {generations}")
    physics = replace(settings.on(physics), max_intervals=settings.intervals)
    out.mkdir(parents=True, exist_ok=True)
    state = _resume(out, settings, physics, allow_version_mix)
    made_with = provenance(physics, settings)
    finished = state is not None and state["generation"] >= generations and (out / "policy.npz").exists()
    if state is None:
        state = _fresh_state(settings, physics)
    es = state["es"]
    bar = tqdm(total=generations, initial=min(state["generation"], generations), desc="train (cma)",
               unit="gen", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    try:
        while state["generation"] < generations:
            started = time.perf_counter()
            state["random"].append(np.random.get_state())
            xs = es.ask()
            futures = [executor.submit(evaluate_candidate, x.tolist(), settings, physics) for x in xs]
            runs = [f.result() for f in futures]
            scores = [score(r, settings.objective) for r in runs]
            _tell(state, xs, scores)
            state["seconds"].append(time.perf_counter() - started)
            top = int(np.argmax(scores))
            if state["best"]["generation"] == state["generation"]:
                state["best"]["runs"] = runs[top]
            row = {"generation": state["generation"], "episodes": len(xs) * settings.episodes,
                   "best_score": scores[top], "mean_score": float(np.mean(scores)),
                   "best_so_far": state["best"]["score"],
                   **{f"best_{k}": float(np.mean([r[k] for r in runs[top]])) for k in
                      ("energy", "avg_delta_s", "net_travel")}}
            state["history"].append(row)
            _write_checkpoint(out / CHECKPOINT, state, made_with)
            bar.update(1)
            bar.set_postfix(best=f"{state['best']['score']:.3f}")
            if on_generation is not None:
                on_generation(row)
    finally:
        bar.close()
    return finish(out, state, made_with, write=not finished)


def finish(out: Path, state: dict[str, Any], made_with: dict[str, Any], write: bool = True) -> dict[str, Any]:
    """Writes the best candidate as ``out/policy.npz`` with its provenance ``made_with`` unless
    ``write`` is false (a finished training resumed: its policy stays as it was); returns the
    training record."""
    settings = TrainSettings(**state["settings"])
    record = {
        "method": "cma (separable CMA-ES, the cma package)",
        "settings": state["settings"], "generations": state["generation"],
        "objective": {"measure": settings.objective, "energy_per_unit": ENERGY_PER_UNIT, "penalty": PENALTY,
                      "energy_budget": settings.energy_budget, "population": settings.population,
                      "formula": f"mean over episodes of {settings.objective} - {PENALTY:g} * "
                                 f"max(0, EnC_tot / n_units - {ENERGY_PER_UNIT:g})"},
        "training_seeds": list(range(TRAINING_SEEDS, TRAINING_SEEDS + settings.episodes)),
        "cma_seed": settings.seed + 1, "episodes_run": sum(r["episodes"] for r in state["history"]),
        **_speed(state, settings),
        "best": {k: v for k, v in state["best"].items() if k != "weights"},
        "history": state["history"],
    }
    policy = Policy.from_flat(state["best"]["weights"], settings.hidden, settings.width, settings.energy_budget)
    if write:
        save_policy(out / "policy.npz", policy, {**record, "provenance": made_with})
    return record


def _fresh_state(settings: TrainSettings, physics: CreatureConfig, history: list | None = None,
                 seconds: list | None = None) -> dict[str, Any]:
    """A training state at generation 0 (a resume replays its generations onto it): a fresh CMA-ES,
    and the curve and timing a checkpoint recorded, if any."""
    return {"settings": asdict(settings), "physics": asdict(physics), "generation": 0,
            "history": [] if history is None else history, "best": None, "es": _new_strategy(settings),
            "scores": [], "random": [], "asked": [], "seconds": [] if seconds is None else seconds}


def _speed(state: dict[str, Any], settings: TrainSettings) -> dict[str, Any]:
    """The wall time of the generations whose time was recorded (a checkpoint of an earlier version
    recorded none) and their episodes per second."""
    timed = [t for t in state["seconds"] if t is not None]
    seconds = float(sum(timed))
    episodes = len(timed) * settings.population * settings.episodes
    return {"wall_seconds": seconds, "timed_generations": len(timed),
            "episodes_per_second": episodes / seconds if seconds > 0 else None}


def _new_strategy(settings: TrainSettings) -> Any:
    """A fresh CMA-ES of ``settings`` (it seeds numpy's global generator, which it draws from)."""
    import cma

    x0 = np.random.default_rng(settings.seed).normal(0.0, 0.1, Policy.size(settings.hidden, settings.width))
    return cma.CMAEvolutionStrategy(x0, settings.sigma, {"popsize": settings.population, "seed": settings.seed + 1,
                                                         "CMA_diagonal": True, "verbose": -9})


def _tell(state: dict[str, Any], xs: list[np.ndarray], scores: list[float]) -> None:
    """Tells CMA-ES one generation's scores and records them, its candidates' digest and the best so far."""
    state["es"].tell(xs, [-s for s in scores])
    state["scores"].append(scores)
    state["asked"].append(_digest(xs))
    state["generation"] += 1
    top = int(np.argmax(scores))
    if state["best"] is None or scores[top] > state["best"]["score"]:
        state["best"] = {"score": scores[top], "generation": state["generation"], "weights": xs[top].tolist(),
                         "runs": None}


def _digest(xs: list[np.ndarray]) -> str:
    return hashlib.sha256(np.asarray(xs, dtype=np.float64).tobytes()).hexdigest()


def _write_checkpoint(path: Path, state: dict[str, Any], made_with: dict[str, Any]) -> None:
    """Writes ``state`` and its provenance ``made_with`` as arrays and JSON, atomically; numpy's
    random state now is the last row."""
    import cma

    meta = {"format": CHECKPOINT_FORMAT, "cma": cma.__version__, "provenance": made_with,
            "settings": state["settings"],
            "physics": state["physics"], "history": state["history"], "asked": state["asked"],
            "seconds": state["seconds"],
            "best_runs": state["best"]["runs"]}
    randoms = [*state["random"], np.random.get_state()]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as file:
        np.savez(file, meta=np.array(json.dumps(meta)), scores=np.array(state["scores"], dtype=np.float64),
                 random_key=np.stack([r[1] for r in randoms]).astype(np.uint32),
                 random_pos=np.array([r[2] for r in randoms], dtype=np.int64),
                 random_has_gauss=np.array([r[3] for r in randoms], dtype=np.int64),
                 random_gauss=np.array([r[4] for r in randoms], dtype=np.float64))
    os.replace(tmp, path)


def _resume(out: Path, settings: TrainSettings, physics: CreatureConfig,
            allow_version_mix: bool = False) -> dict[str, Any] | None:
    """The training state of ``out``'s checkpoint (None: there is none), CMA-ES rebuilt by replay.

    Raises:
        CheckpointError: naming the file and what is wrong with it.
        VersionMismatch: made with other numeric versions (unless ``allow_version_mix``).
    """
    import cma

    if (out / OLD_CHECKPOINT).exists():
        raise CheckpointError(
            f"{out / OLD_CHECKPOINT} is a checkpoint of the old pickle format, which is never loaded (unpickling "
            "runs whatever code a file holds); start over: delete it, or train into another --out (it cannot be "
            "converted: it lacks the scores of every candidate, which a resume replays)")
    path = out / CHECKPOINT
    if not path.exists():
        return None
    arrays = _read_checkpoint(path)
    try:
        meta = json.loads(str(arrays["meta"]))
    except ValueError as exc:
        raise CheckpointError(f"{path}: its meta is not JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    made_with = meta.get("provenance")
    check_versions(made_with if isinstance(made_with, dict) else None, str(path), allow_version_mix)
    if meta.get("cma") != cma.__version__:
        raise CheckpointError(f"{path} was made with cma {meta.get('cma')}, this is cma {cma.__version__}: "
                              "resume with that version, or delete the checkpoint to start again")
    if meta.get("settings") != _as_json(asdict(settings)) or meta.get("physics") != _as_json(asdict(physics)):
        stored = meta.get("settings") if isinstance(meta.get("settings"), dict) else {}
        changed = sorted(k for k, v in _as_json(asdict(settings)).items() if stored.get(k) != v)
        raise CheckpointError(f"{path} was made with other settings ({', '.join(changed) or 'the creature'}); "
                              "train into another --out, or delete the checkpoint to start again")
    scores = _checked(path, arrays, "scores", np.float64, (-1, settings.population))
    generations = len(scores)
    random_key = _checked(path, arrays, "random_key", np.uint32, (generations + 1, MT_STATE))
    random_pos = _checked(path, arrays, "random_pos", np.int64, (generations + 1,))
    random_has_gauss = _checked(path, arrays, "random_has_gauss", np.int64, (generations + 1,))
    random_gauss = _checked(path, arrays, "random_gauss", np.float64, (generations + 1,))
    if generations < 1 or ((random_pos < 0) | (random_pos > MT_STATE)).any() or not np.isin(
            random_has_gauss, (0, 1)).all():
        raise CheckpointError(f"{path}: no generation, or numpy random states out of range")
    history, asked, best_runs = meta.get("history"), meta.get("asked"), meta.get("best_runs")
    if not (isinstance(history, list) and isinstance(asked, list) and len(history) == len(asked) == generations
            and all(isinstance(row, dict) for row in history)):
        raise CheckpointError(f"{path}: its history and digests do not list its {generations} generations")
    if not (isinstance(best_runs, list) and len(best_runs) == settings.episodes
            and all(isinstance(run, dict) for run in best_runs)):
        raise CheckpointError(f"{path}: the best candidate's runs are not {settings.episodes} runs")
    state = _fresh_state(settings, physics, history=history,
                         seconds=_recorded_seconds(meta.get("seconds"), generations))
    randoms = [("MT19937", random_key[k], int(random_pos[k]), int(random_has_gauss[k]), float(random_gauss[k]))
               for k in range(generations + 1)]
    for k in range(generations):
        values = scores[k].tolist()
        if (history[k].get("generation"), history[k].get("best_score"), history[k].get("mean_score")) != (
                k + 1, max(values), float(np.mean(values))):
            raise CheckpointError(f"{path}: generation {k + 1}'s row of the history does not match its scores")
        np.random.set_state(randoms[k])
        state["random"].append(np.random.get_state())
        xs = state["es"].ask()
        if _digest(xs) != asked[k]:
            raise CheckpointError(f"{path}: replaying generation {k + 1} does not give the candidates it "
                                  "evaluated (a tampered score or random state)")
        _tell(state, xs, values)
    np.random.set_state(randoms[generations])
    state["best"]["runs"] = best_runs
    return state


def _recorded_seconds(seconds: Any, generations: int) -> list[float | None]:
    """Each generation's wall time as a checkpoint recorded it (None where it did not: an earlier
    version's, or not numbers); the timing is a report, never part of the replay."""
    if not (isinstance(seconds, list) and len(seconds) == generations):
        return [None] * generations
    return [float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t >= 0
            else None for t in seconds]


def _read_checkpoint(path: Path) -> dict[str, np.ndarray]:
    """The arrays of ``path``, exactly the checkpoint's and no pickled object among them."""
    names = {"meta", "scores", "random_key", "random_pos", "random_has_gauss", "random_gauss"}
    try:
        with np.load(path, allow_pickle=False) as data:
            if set(data.files) != names:
                raise CheckpointError(f"{path}: arrays {sorted(set(data.files) ^ names)} missing or unexpected")
            return {name: data[name] for name in names}
    except CheckpointError:
        raise
    except (OSError, ValueError, TypeError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        raise CheckpointError(f"{path} is not a readable checkpoint (truncated, or not an .npz of arrays: "
                              f"{type(exc).__name__}); delete it to start again") from None


def _checked(path: Path, arrays: Mapping[str, np.ndarray], name: str, dtype: type,
             shape: tuple[int, ...]) -> np.ndarray:
    """``arrays[name]``, refused unless of ``dtype`` and ``shape`` (-1: any length) and finite."""
    array = arrays[name]
    if array.dtype != dtype or array.ndim != len(shape) or any(
            want not in (-1, got) for want, got in zip(shape, array.shape)):
        raise CheckpointError(f"{path}: {name} is {array.dtype} of shape {array.shape}, not "
                              f"{np.dtype(dtype)} of shape {tuple('any' if n == -1 else n for n in shape)}")
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise CheckpointError(f"{path}: {name} holds values that are not finite")
    return array


def _as_json(value: Any) -> Any:
    """``value`` as JSON gives it back (tuples as lists), to compare with a checkpoint's."""
    return json.loads(json.dumps(value))
