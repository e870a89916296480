"""Independent PPO with parameter sharing on the creature: stable-baselines3 through SuperSuit.

Every cube is an agent; one policy network drives them all (parameter sharing): SuperSuit
turns the PettingZoo env into a vector env with one slot per agent, so SB3's PPO sees
``n_units x creatures`` independent single-agent envs that share its weights. Each agent
acts on its own observation only, as SelfEx's units do.

Two things SB3 needs that SuperSuit's own SB3 adapter does not give, both in
:class:`TimeLimitAwareVecEnv`:

* **Truncation.** The creature's episodes end only by a time limit (a truncation), but
  SuperSuit folds truncation into ``done``, so SB3 would treat the last state as terminal
  and never bootstrap. The adapter marks those dones ``info["TimeLimit.truncated"]``,
  with the ``terminal_observation`` SuperSuit already stores, which SB3 honours: it adds
  ``gamma * V(terminal_observation)`` to the last reward.
* **Seeding.** ``PPO(seed=...)`` calls ``env.seed``, which SuperSuit's ConcatVecEnv lacks;
  the adapter keeps the seed for the next reset (creature ``i`` gets ``seed + i``).

Usage (needs the ``rl`` extra: ``pip install -e '.[rl]'``; see the README for a CPU-only torch)::

    python examples/ppo_parameter_sharing.py --timesteps 60000 \\
        --figure docs/figures/ppo_learning_curve.png --json docs/marl-results.json

trains once with ``reward="planar"`` and once with ``reward="paper"``, then measures each
learned policy (deterministic actions), a policy that lifts every unit, the five patterns
and SelfEx with the project's own measures, EnC_tot and avgΔS, and the height reached
(docs/marl.md shows the results).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import supersuit as ss
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.io import write_json
from selfex_marl.runtime.metrics import EpisodeMetrics
from selfex_marl.runtime.observer import EpisodeObserver
from selfex_marl.runtime.runner import run_episode

REWARDS = ("planar", "paper")


class TimeLimitAwareVecEnv(SB3VecEnvWrapper):
    """SuperSuit's SB3 adapter that tells SB3 which dones are time limits, and can be seeded."""

    def __init__(self, venv) -> None:
        super().__init__(venv)
        self._seed: int | None = None

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Keeps ``seed`` for the next reset (SB3 calls this from ``PPO(seed=...)``)."""
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._seed = seed
        observations, self.reset_infos = self.venv.reset(seed=self._seed, options=options)
        self._seed = None  # later resets continue each creature's stream
        return observations

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":  # SuperSuit's vector env cannot answer this one
            return [self.render_mode] * self.num_envs
        return super().get_attr(attr_name, indices)

    def step_wait(self):
        observations, rewards, terminations, truncations, infos = self.venv.step_wait()
        for info, terminated, truncated in zip(infos, terminations, truncations):
            info["TimeLimit.truncated"] = bool(truncated and not terminated)
        return observations, rewards, np.logical_or(terminations, truncations), infos


def make_agents_vec_env(config: CreatureConfig, creatures: int) -> TimeLimitAwareVecEnv:
    """``creatures`` copies of the creature as one SB3 vector env of ``n_units x creatures`` agents."""
    vec = ss.pettingzoo_env_to_vec_env_v1(CreatureEnv(config))
    return TimeLimitAwareVecEnv(ss.concat_vec_envs_v1(vec, creatures, num_cpus=0, base_class="gymnasium"))


def make_training_env(config: CreatureConfig, creatures: int, gamma: float) -> VecNormalize:
    """:func:`make_agents_vec_env` with episode statistics and normalised observations and rewards.

    The normalisation (SB3's ``VecNormalize``, running statistics) matters here: positions
    span the arena while velocities stay under an edge per second.
    """
    return VecNormalize(VecMonitor(make_agents_vec_env(config, creatures)), gamma=gamma)


class LearningCurve(BaseCallback):
    """Records, after each rollout, the mean return of the last 100 agent-episodes."""

    def __init__(self) -> None:
        super().__init__()
        self.points: list[dict[str, float]] = []
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        returns = [episode["r"] for episode in self.model.ep_info_buffer]
        if returns:
            self.points.append({"timesteps": int(self.num_timesteps), "mean_return": float(np.mean(returns)),
                                "seconds": time.perf_counter() - self._start})


def train(config: CreatureConfig, timesteps: int, seed: int, creatures: int = 2,
          **ppo_options: Any) -> tuple[PPO, LearningCurve, float]:
    """Trains one shared policy; returns it, its learning curve and agent-steps per second."""
    torch.set_num_threads(1)  # deterministic, and fair on a shared machine
    options = dict(n_steps=100, batch_size=500, n_epochs=10, learning_rate=3e-4, gamma=0.99, ent_coef=0.0)
    options.update(ppo_options)
    env = make_training_env(config, creatures, options["gamma"])
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **options)
    curve = LearningCurve()
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=curve)
    return model, curve, model.num_timesteps / (time.perf_counter() - start)


def vec_env_speed(config: CreatureConfig, steps: int, creatures: int = 2) -> float:
    """Agent-steps per second of the same vector env with random actions and no learning."""
    vec = make_agents_vec_env(config, creatures)
    vec.seed(0)
    vec.reset()
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps):
        vec.step_async(rng.uniform(-1, 1, (vec.num_envs, 3)).astype(np.float32))
        vec.step_wait()
    rate = steps * vec.num_envs / (time.perf_counter() - start)
    vec.close()
    return rate


class HeightObserver(EpisodeObserver):
    """Tracks the highest cube centre of an episode (cube edges above the floor)."""

    def __init__(self) -> None:
        self.highest = 0.0

    def on_step(self, env: CreatureEnv, infos: dict[str, dict[str, Any]]) -> None:
        self.highest = max(self.highest, float(env.unit_positions()[:, 2].max() / env.config.cube_edge))


def evaluate_policy(act: Callable[[np.ndarray], np.ndarray], config: CreatureConfig) -> dict[str, float]:
    """One episode of a policy; EnC_tot, avgΔS, the height reached, and each reward's return.

    ``act`` maps the live agents' observations (agents x 14) to their actions. The episode
    runs in one env per reward, in lockstep: the reward does not change the physics, so
    both see the same trajectory, and each reports its own return (mean over agents).
    """
    envs = {reward: CreatureEnv(replace(config, reward=reward)) for reward in REWARDS}
    observations = {reward: env.reset(seed=0)[0] for reward, env in envs.items()}
    returns = dict.fromkeys(REWARDS, 0.0)
    first = envs[REWARDS[0]]
    metrics, height = EpisodeMetrics(tuple(first.possible_agents)), HeightObserver()
    while first.agents:
        actions = dict(zip(first.agents, act(np.stack([observations[REWARDS[0]][a] for a in first.agents]))))
        for reward, env in envs.items():
            observations[reward], rewards, _, _, infos = env.step(actions)
            returns[reward] += float(np.mean(list(rewards.values())))
        metrics.add_step(infos)
        height.on_step(first, infos)
    for env in envs.values():
        env.close()
    return {**metrics.summary(), "highest": height.highest, "intervals": metrics.intervals,
            **{f"return_{reward}": value for reward, value in returns.items()}}


def ppo_actor(model: PPO) -> Callable[[np.ndarray], np.ndarray]:
    """The learned policy's deterministic actions, on observations normalised as in training."""
    normalise = model.get_env().normalize_obs
    return lambda batch: model.predict(normalise(batch), deterministic=True)[0]


def lift(batch: np.ndarray) -> np.ndarray:
    """Every unit pushes paper +Y (up) with all its force: the flying the Euclidean reward pays for."""
    return np.tile(np.array([0.0, 1.0, 0.0], np.float32), (len(batch), 1))


def evaluate_controller(name: str, config: CreatureConfig, seed: int, repertoires=None) -> dict[str, float]:
    """One episode of a pattern or SelfEx through the project's runner, with the same measures."""
    height = HeightObserver()
    result = run_episode(name, config, seed, options={"repertoires": repertoires}, observers=[height])
    return {**result.metrics.summary(), "highest": height.highest, "intervals": result.metrics.intervals}


def plot_curves(curves: dict[str, list[dict[str, float]]], path: Path) -> None:
    """Draws each reward's learning curve (mean agent-episode return against agent-steps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for reward, points in curves.items():
        ax.plot([p["timesteps"] for p in points], [p["mean_return"] for p in points], label=f'reward="{reward}"')
    ax.set_xlabel("agent-steps (one cube, one clock phase)")
    ax.set_ylabel("mean episode return of one agent")
    ax.set_title("PPO with parameter sharing on the 10-cube creature")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=60_000, help="agent-steps per reward (default 60000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the training (default 0)")
    parser.add_argument("--train-intervals", type=int, default=25, help="training episode length (default 25)")
    parser.add_argument("--eval-intervals", type=int, default=50, help="evaluation episode length (default 50)")
    parser.add_argument("--selfex-seeds", type=int, default=3, help="SelfEx runs, seeds 0.. (default 3)")
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/ppo_learning_curve.png"))
    parser.add_argument("--json", type=Path, default=Path("docs/marl-results.json"))
    args = parser.parse_args(argv)

    physics = CreatureConfig()
    command = sys.argv[1:] if argv is None else argv
    results: dict[str, Any] = {"command": " ".join(["python examples/ppo_parameter_sharing.py", *command]),
                               "physics": asdict(physics),
                               "timesteps": args.timesteps, "seed": args.seed, "policies": {}, "controllers": {}}
    curves = {}
    evaluation = replace(physics, max_intervals=args.eval_intervals)
    results["env_agent_steps_per_second"] = vec_env_speed(replace(physics, max_intervals=args.train_intervals), 100)
    print(f"vector env alone: {results['env_agent_steps_per_second']:.0f} agent-steps/s", flush=True)
    for reward in REWARDS:
        model, curve, rate = train(replace(physics, reward=reward, max_intervals=args.train_intervals),
                                   args.timesteps, args.seed)
        curves[reward] = curve.points
        measured = evaluate_policy(ppo_actor(model), evaluation)
        results["policies"][reward] = {**measured, "agent_steps_per_second": rate, "curve": curve.points}
        print(f"PPO reward={reward}: {rate:.0f} agent-steps/s; EnC_tot {measured['energy']:.2f}, "
              f"avgΔS {measured['avg_delta_s']:.3f}, highest {measured['highest']:.1f} edges", flush=True)
    results["policies"]["lift"] = evaluate_policy(lift, evaluation)
    for name in PATTERN_NAMES:
        results["controllers"][name] = evaluate_controller(name, evaluation, 0)
    repertoires = run_pre_experiment(evaluation).repertoires
    selfex = [evaluate_controller("selfex", evaluation, seed, repertoires) for seed in range(args.selfex_seeds)]
    results["controllers"]["SelfEx"] = {key: float(np.mean([run[key] for run in selfex])) for key in selfex[0]}
    results["controllers"]["SelfEx"]["seeds"] = args.selfex_seeds
    for name, row in {**results["policies"], **results["controllers"]}.items():
        returns = "".join(f", return {r} {row[f'return_{r}']:.2f}" for r in REWARDS if f"return_{r}" in row)
        print(f"{name}: EnC_tot {row['energy']:.2f}, avgΔS {row['avg_delta_s']:.3f}, "
              f"highest {row['highest']:.1f} edges{returns}")
    plot_curves(curves, args.figure)
    write_json(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
