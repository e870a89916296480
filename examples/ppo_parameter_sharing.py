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
and SelfEx with the project's own measures, EnC_tot, avgΔS and net travel, and the height
reached (docs/marl.md shows the results). ``--message-width W`` turns the environment's
neighbour channel on (each action ends with ``2 W`` message floats, each observation with
what the neighbours sent); ``--energy-budget E`` holds every cube to ``E`` per interval
(:class:`~selfex_marl.envs.energy_budget.EnergyBudget`), in training and evaluation.
``examples/ppo_messages.py`` trains with and without messages, several seeds each.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import supersuit as ss
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

from selfex_marl.config import CreatureConfig
from selfex_marl.energy import check_budget
from selfex_marl.envs.creature import CreatureEnv
from selfex_marl.envs.energy_budget import EnergyBudget
from selfex_marl.envs.frames import ground_xz
from selfex_marl.observation import FORCE, action_size
from selfex_marl.runtime.pre_experiment import run_pre_experiment
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.io import write_json
from selfex_marl.runtime.metrics import EpisodeMetrics, centre_travel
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


def make_env(config: CreatureConfig, energy_budget: float | None = None):
    """The creature's ParallelEnv, held to ``energy_budget`` per cube and interval (None: no budget)."""
    env = CreatureEnv(config)
    return env if energy_budget is None else EnergyBudget(env, energy_budget)


def make_agents_vec_env(config: CreatureConfig, creatures: int,
                        energy_budget: float | None = None) -> TimeLimitAwareVecEnv:
    """``creatures`` copies of the creature as one SB3 vector env of ``n_units x creatures`` agents."""
    vec = ss.pettingzoo_env_to_vec_env_v1(make_env(config, energy_budget))
    return TimeLimitAwareVecEnv(ss.concat_vec_envs_v1(vec, creatures, num_cpus=0, base_class="gymnasium"))


def make_training_env(config: CreatureConfig, creatures: int, gamma: float,
                      energy_budget: float | None = None) -> VecNormalize:
    """:func:`make_agents_vec_env` with episode statistics and normalised observations and rewards.

    The normalisation (SB3's ``VecNormalize``, running statistics) matters here: positions
    span the arena while velocities stay under an edge per second.
    """
    return VecNormalize(VecMonitor(make_agents_vec_env(config, creatures, energy_budget)), gamma=gamma)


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
          energy_budget: float | None = None, **ppo_options: Any) -> tuple[PPO, LearningCurve, float]:
    """Trains one shared policy; returns it, its learning curve and agent-steps per second."""
    torch.set_num_threads(1)  # deterministic, and fair on a shared machine
    options = dict(n_steps=100, batch_size=500, n_epochs=10, learning_rate=3e-4, gamma=0.99, ent_coef=0.0)
    options.update(ppo_options)
    env = make_training_env(config, creatures, options["gamma"], energy_budget)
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
        vec.step_async(rng.uniform(-1, 1, (vec.num_envs, action_size(config.message_width))).astype(np.float32))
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


def evaluate_policy(act: Callable[[np.ndarray], np.ndarray], config: CreatureConfig, seed: int = 0,
                    energy_budget: float | None = None, rewards: Sequence[str] = REWARDS) -> dict[str, float]:
    """One episode of a policy from start ``seed``; EnC_tot, avgΔS, net travel, the height
    reached, and the return under each of ``rewards``.

    ``act`` maps the live agents' observations (agents x observation size) to their actions.
    The episode runs in one env per reward, in lockstep: the reward does not change the
    physics, so all see the same trajectory, and each reports its own return (mean over
    agents).
    """
    envs = {reward: make_env(replace(config, reward=reward), energy_budget) for reward in rewards}
    observations = {reward: env.reset(seed=seed)[0] for reward, env in envs.items()}
    returns = dict.fromkeys(rewards, 0.0)
    first = envs[rewards[0]]
    metrics, height = EpisodeMetrics(tuple(first.possible_agents)), HeightObserver()
    positions = [first.unwrapped.unit_positions()]
    while first.agents:
        actions = dict(zip(first.agents, act(np.stack([observations[rewards[0]][a] for a in first.agents]))))
        for reward, env in envs.items():
            observations[reward], paid, _, _, infos = env.step(actions)
            returns[reward] += float(np.mean(list(paid.values())))
        metrics.add_step(infos)
        height.on_step(first.unwrapped, infos)
        positions.append(first.unwrapped.unit_positions())
    for env in envs.values():
        env.close()
    travel = centre_travel(ground_xz(np.stack(positions)), metrics.intervals, config.cube_edge)
    return {**metrics.summary(), "net_travel": travel, "highest": height.highest, "intervals": metrics.intervals,
            **{f"return_{reward}": value for reward, value in returns.items()}}


def ppo_actor(model: PPO) -> Callable[[np.ndarray], np.ndarray]:
    """The learned policy's deterministic actions, on observations normalised as in training."""
    normalise = model.get_env().normalize_obs
    return lambda batch: model.predict(normalise(batch), deterministic=True)[0]


def lift(batch: np.ndarray, message_width: int = 0) -> np.ndarray:
    """Every unit pushes paper +Y (up) with all its force, and sends nothing: the flying the
    Euclidean reward pays for."""
    action = np.zeros(action_size(message_width), np.float32)
    action[FORCE] = (0.0, 1.0, 0.0)
    return np.tile(action, (len(batch), 1))


def evaluate_controller(name: str, config: CreatureConfig, seed: int, repertoires=None) -> dict[str, float]:
    """One episode of a pattern or SelfEx through the project's runner, with the same measures."""
    height = HeightObserver()
    result = run_episode(name, config, seed, options={"repertoires": repertoires}, observers=[height])
    return {**result.metrics.summary(), "net_travel": result.net_travel, "highest": height.highest,
            "intervals": result.metrics.intervals}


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
    parser.add_argument("--message-width", type=int, default=0,
                        help="the env's neighbour channel: W floats to each neighbour (default 0: none)")
    parser.add_argument("--energy-budget", type=float, default=None,
                        help="energy per cube and interval the policies may spend (default: no budget)")
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/ppo_learning_curve.png"))
    parser.add_argument("--json", type=Path, default=Path("docs/marl-results.json"))
    args = parser.parse_args(argv)

    try:
        physics = CreatureConfig(message_width=args.message_width)
        budget = check_budget(args.energy_budget)
    except ValueError as exc:  # a ConfigError naming the field, or the budget's
        parser.error(str(exc))
    command = sys.argv[1:] if argv is None else argv
    results: dict[str, Any] = {"command": " ".join(["python examples/ppo_parameter_sharing.py", *command]),
                               "physics": asdict(physics), "energy_budget": budget,
                               "timesteps": args.timesteps, "seed": args.seed, "policies": {}, "controllers": {}}
    curves = {}
    evaluation = replace(physics, max_intervals=args.eval_intervals)
    results["env_agent_steps_per_second"] = vec_env_speed(replace(physics, max_intervals=args.train_intervals), 100)
    print(f"vector env alone: {results['env_agent_steps_per_second']:.0f} agent-steps/s", flush=True)
    for reward in REWARDS:
        model, curve, rate = train(replace(physics, reward=reward, max_intervals=args.train_intervals),
                                   args.timesteps, args.seed, energy_budget=budget)
        curves[reward] = curve.points
        measured = evaluate_policy(ppo_actor(model), evaluation, energy_budget=budget)
        results["policies"][reward] = {**measured, "agent_steps_per_second": rate, "curve": curve.points}
        print(f"PPO reward={reward}: {rate:.0f} agent-steps/s; EnC_tot {measured['energy']:.2f}, "
              f"avgΔS {measured['avg_delta_s']:.3f}, highest {measured['highest']:.1f} edges", flush=True)
    results["policies"]["lift"] = evaluate_policy(lambda batch: lift(batch, args.message_width), evaluation,
                                                  energy_budget=budget)
    patterns = replace(evaluation, message_width=0)  # the runner's controllers talk on its bus, not the env's
    for name in PATTERN_NAMES:
        results["controllers"][name] = evaluate_controller(name, patterns, 0)
    repertoires = run_pre_experiment(patterns).repertoires
    selfex = [evaluate_controller("selfex", patterns, seed, repertoires) for seed in range(args.selfex_seeds)]
    results["controllers"]["SelfEx"] = {key: float(np.mean([run[key] for run in selfex])) for key in selfex[0]}
    results["controllers"]["SelfEx"]["seeds"] = args.selfex_seeds
    for name, row in {**results["policies"], **results["controllers"]}.items():
        returns = "".join(f", return {r} {row[f'return_{r}']:.2f}" for r in REWARDS if f"return_{r}" in row)
        print(f"{name}: EnC_tot {row['energy']:.2f}, avgΔS {row['avg_delta_s']:.3f}, "
              f"net travel {row['net_travel']:.3f}, highest {row['highest']:.1f} edges{returns}")
    plot_curves(curves, args.figure)
    write_json(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
