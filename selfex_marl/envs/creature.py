"""The chain-of-cubes creature as a PettingZoo ``ParallelEnv``.

Agents
    ``unit_0`` ... ``unit_{n-1}``, one per cube, ``unit_0`` at one end of the chain.

Step
    One ``step()`` is one clock phase: ``t_eval / 2`` seconds of physics. Phases
    alternate P, N, P, N, ...; an interval (the paper's time interval ``T_eval``) is one
    P step followed by one N step. The clock is an environment-level signal, the only
    variable every agent shares.

Observation (per agent, ``float64``, shape (14,)): the agent's own cube only.

    ======  ==========================================================
    index   content
    ======  ==========================================================
    0-3     orientation quaternion ``(w, x, y, z)`` in the world frame
    4-6     centre position in the world frame (MuJoCo axes, z up)
    7-9     linear velocity in the world frame
    10-12   angular velocity in the world frame
    13      clock for the coming step: +1 = phase P, -1 = phase N
    ======  ==========================================================

    World axes are MuJoCo's (z up). The paper's ground plane XZ is MuJoCo's xy plane
    (paper X = x, paper Z = -y: see :mod:`selfex_marl.envs.frames`).

Action (per agent): ``Box(-1, 1, (3,), float32)``, the force at the cube's centre in the
cube's own frame, with the paper's labels: X along the chain, Y up at rest, Z = X × Y.
If its L1 norm ``|mx|+|my|+|mz|`` exceeds 1 it is scaled down to norm 1 (the paper's
``M_g <= 1``); ``infos[agent]["applied_force"]`` is the force actually applied.
A force of 1 is ``force_scale`` newtons.

Reward (per agent, per step): eq. 1(b)'s fitness of the step, ``ΔS / (1 + EnC)``, with
``ΔS`` the cube's displacement during the phase and ``EnC`` its energy (L1 norm of the
applied force) in the phase.

Infos (per agent): ``phase`` ("P"/"N") and ``interval`` of the step just taken,
``energy`` (this phase), ``applied_force``; after each N step also ``delta_s`` (the
cube's ΔS over the interval: distance between its centre at the start and at the end)
and ``interval_energy`` (P + N, in [0, 2]). ``perturbation`` (the angular impulse, world
frame) when one hit the cube; ``physics_error`` when the simulation blew up.

Episode end
    Truncation after ``max_intervals`` intervals (a time limit is never a
    termination), or at once when the physics blows up (MuJoCo's warning that it met a
    bad position, velocity or acceleration and reset, or a non-finite state); then every info carries ``physics_error`` and the
    observations are the last finite ones. There is no termination.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import mujoco
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature_model import build_model, unit_name
from selfex_marl.envs.rendering import FrameRenderer, HumanViewer
from selfex_marl.envs.scale_friction import ScaleFriction
from selfex_marl.observation import (
    ANGULAR_VELOCITY,
    CLOCK_INDEX,
    CLOCK_VALUES,
    LINEAR_VELOCITY,
    OBS_SIZE,
    ORIENTATION,
    PHASES,
    POSITION,
)

_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC,
)
_OBS_LOW = np.array([-1.0] * 4 + [-np.inf] * 9 + [-1.0])
_OBS_HIGH = np.array([1.0] * 4 + [np.inf] * 9 + [1.0])


class CreatureEnv(ParallelEnv):
    """A chain of cubes on a walled floor; one PettingZoo agent per cube (see module doc)."""

    metadata = {"name": "creature_v0", "render_modes": ["human", "rgb_array"], "render_fps": 30}

    def __init__(self, config: CreatureConfig | None = None, render_mode: str | None = None) -> None:
        self.config = config if config is not None else CreatureConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is invalid; use one of {self.metadata['render_modes']} or None")
        self.render_mode = render_mode
        self.model = build_model(self.config)
        self.data = mujoco.MjData(self.model)
        n = self.config.n_units
        self.possible_agents = [unit_name(i) for i in range(n)]
        self.agents: list[str] = []
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self._body_ids = np.array([
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, a) for a in self.possible_agents
        ])
        self._observation_space = spaces.Box(_OBS_LOW, _OBS_HIGH, dtype=np.float64)
        self._action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.observation_spaces = {a: self._observation_space for a in self.possible_agents}
        self.action_spaces = {a: self._action_space for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, (n * (OBS_SIZE - 1) + 1,), dtype=np.float64)
        self.np_random = np.random.default_rng()
        self._step_count = 0
        self._observations = np.zeros((n, OBS_SIZE))
        self._interval_start = np.zeros((n, 3))
        self._phase_energy = np.zeros(n)
        self._frame_renderer: FrameRenderer | None = None
        self._viewer: HumanViewer | None = None
        self._substep_hook: Callable[[mujoco.MjData], None] | None = None
        self._substep_every = 1
        self._scale_friction = (
            ScaleFriction(self.model, self.config, self._body_ids) if self.config.scale_friction > 0 else None
        )

    # -- PettingZoo API -------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        """Returns the (shared) observation space of ``agent``."""
        self._agent_index(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        """Returns the (shared) action space of ``agent``."""
        self._agent_index(agent)
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Puts the chain at rest, straight along x in the middle of the arena.

        Args:
            seed: seeds the generator used for perturbations.
            options: unused; accepted for API compatibility.

        Returns:
            ``(observations, infos)``, as PettingZoo specifies.
        """
        if seed is not None or self._step_count == 0:
            self.np_random = np.random.default_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self.agents = list(self.possible_agents)
        self._step_count = 0
        self._observations = self._read_observations(CLOCK_VALUES[0])
        self._interval_start = self.unit_positions()
        self._phase_energy = np.zeros(self.config.n_units)
        self._render_human()
        return self._observation_dict(), {a: {} for a in self.agents}

    def step(self, actions: Mapping[str, Any]):
        """Applies one force per agent for one clock phase (see the module doc).

        Raises:
            ValueError: an action is not finite, of the wrong shape or not numeric, for an
                unknown agent, or a live agent has none. Raised before anything is applied.
            RuntimeError: the episode is over (call ``reset``).
        """
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        forces = self._validated_forces(actions)
        phase = self._step_count % 2
        interval = self._step_count // 2
        energy = np.abs(forces).sum(axis=1)
        start = self.unit_positions()
        warnings_before = self._instability_warnings()
        phase_start = self.data.time
        self.data.ctrl[:] = forces.ravel()
        perturbations = self._simulate_phase()
        error = self._physics_error(warnings_before, phase_start)
        self._step_count += 1
        infos: dict[str, dict[str, Any]] = {}
        if error is not None:
            rewards = {a: 0.0 for a in self.agents}
            infos = {a: {"phase": PHASES[phase], "interval": interval, "physics_error": error} for a in self.agents}
        else:
            next_clock = CLOCK_VALUES[self._step_count % 2]
            self._observations = self._read_observations(next_clock)
            end = self.unit_positions()
            moved = np.linalg.norm(end - start, axis=1)
            fitness = moved / (1.0 + energy)  # eq. 1(b), per step
            interval_done = phase == 1
            delta_s = np.linalg.norm(end - self._interval_start, axis=1) if interval_done else None
            rewards = {}
            for agent in self.agents:
                i = self._index[agent]
                rewards[agent] = float(fitness[i])
                info = {
                    "phase": PHASES[phase], "interval": interval, "energy": float(energy[i]),
                    "applied_force": forces[i].copy(),
                }
                if interval_done:
                    info["delta_s"] = float(delta_s[i])
                    info["interval_energy"] = float(self._phase_energy[i] + energy[i])
                if i in perturbations:
                    info["perturbation"] = perturbations[i]
                infos[agent] = info
            if interval_done:
                self._interval_start = end
            self._phase_energy = energy
        time_up = self._step_count >= 2 * self.config.max_intervals
        truncations = {a: error is not None or time_up for a in self.agents}
        terminations = {a: False for a in self.agents}
        observations = self._observation_dict()
        if error is not None or time_up:
            self.agents = []
        self._render_human()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> NDArray[np.float64]:
        """Returns the whole creature: every cube's observation without the clock, then the clock."""
        return np.concatenate([self._observations[:, :CLOCK_INDEX].ravel(), self._observations[:1, CLOCK_INDEX]])

    def render(self) -> NDArray[np.uint8] | None:
        """Returns an HxWx3 ``uint8`` frame in ``rgb_array`` mode; syncs the viewer in ``human`` mode."""
        if self.render_mode == "rgb_array":
            if self._frame_renderer is None:
                self._frame_renderer = FrameRenderer(self.model)
            return self._frame_renderer.render(self.data)
        if self.render_mode == "human":
            self._render_human()
        return None

    def close(self) -> None:
        """Releases the renderer and the viewer."""
        if self._frame_renderer is not None:
            self._frame_renderer.close()
            self._frame_renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    def set_substep_hook(self, hook: Callable[[mujoco.MjData], None] | None, every: int = 1) -> None:
        """Calls ``hook(data)`` every ``every`` physics steps inside each phase, e.g. to log poses.

        The physics is unchanged: a phase runs the same ``mj_step`` sequence, in chunks.
        After ``mj_step``, ``data.xpos`` and the like are one physics step behind ``qpos``;
        a hook may call ``mj_kinematics`` (derived quantities only) but must not change the
        state. ``None`` removes the hook.

        Raises:
            ValueError: ``every`` is not a positive int.
        """
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a positive int, got {every!r}")
        self._substep_hook, self._substep_every = hook, every

    # -- helpers ----------------------------------------------------------------------

    @property
    def interval(self) -> int:
        """Index of the interval the next step belongs to."""
        return self._step_count // 2

    @property
    def clock(self) -> float:
        """The clock for the next step: +1 (P) or -1 (N)."""
        return CLOCK_VALUES[self._step_count % 2]

    def _agent_index(self, agent: str) -> int:
        try:
            return self._index[agent]
        except (KeyError, TypeError):
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents[0]}..{self.possible_agents[-1]}") from None

    def _validated_forces(self, actions: Mapping[str, Any]) -> NDArray[np.float64]:
        """Checks every action and returns the forces (n, 3) to apply, L1-limited to 1."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a mapping from agent id to action, got {type(actions).__name__}")
        forces = np.zeros((self.config.n_units, 3))
        for agent, action in actions.items():
            i = self._agent_index(agent)
            if agent not in self.agents:
                raise ValueError(f"agent {agent!r} is not live in this episode")
            try:
                vector = np.asarray(action, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"action for {agent!r} cannot be cast to float: {exc}") from None
            if vector.shape != (3,):
                raise ValueError(f"action for {agent!r} has shape {vector.shape}; expected (3,)")
            if not np.all(np.isfinite(vector)):
                raise ValueError(f"action for {agent!r} is not finite: {vector.tolist()}")
            forces[i] = vector
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        norm = np.abs(forces).sum(axis=1)
        over = norm > 1.0
        forces[over] /= norm[over, None]  # the paper's M_g <= 1
        return forces

    def _simulate_phase(self) -> dict[int, NDArray[np.float64]]:
        """Runs one phase of physics; returns the perturbations applied, by unit index."""
        steps = self.config.steps_per_phase
        cfg = self.config
        if cfg.perturbation_probability == 0.0 or self.np_random.random() >= cfg.perturbation_probability:
            self._advance(steps)
            return {}
        unit = int(self.np_random.integers(cfg.n_units))
        direction = self.np_random.normal(size=3)
        impulse = cfg.perturbation_strength * direction / np.linalg.norm(direction)
        body = self._body_ids[unit]
        self.data.xfrc_applied[body, 3:] = impulse / cfg.timestep  # an angular impulse over one step
        self._physics_steps(1)
        self.data.xfrc_applied[body, 3:] = 0.0
        self._advance(steps - 1)
        return {unit: impulse}

    def _advance(self, steps: int) -> None:
        """Runs ``steps`` physics steps, calling the substep hook between chunks."""
        if self._substep_hook is None:
            if steps:
                self._physics_steps(steps)
            return
        done = 0
        while done < steps:
            chunk = min(self._substep_every, steps - done)
            self._physics_steps(chunk)
            done += chunk
            if done < steps:  # the phase's end is the step's own observation
                self._substep_hook(self.data)

    def _physics_steps(self, nstep: int) -> None:
        """The one call that advances the physics: ``mj_step``, with the scale friction if on."""
        if self._scale_friction is None:
            mujoco.mj_step(self.model, self.data, nstep=nstep)
        else:
            self._scale_friction.step(self.model, self.data, nstep)

    def _instability_warnings(self) -> int:
        """Counts MuJoCo's warnings that it reset an unstable simulation."""
        return sum(self.data.warning[w].number for w in _INSTABILITY_WARNINGS)

    def _physics_error(self, warnings_before: int, phase_start: float) -> str | None:
        where = f"in the phase starting at t={phase_start:.3f} s"
        if self._instability_warnings() > warnings_before:
            return f"physics blow-up: MuJoCo warned of a bad position, velocity or acceleration {where}"
        if not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
            return f"physics blow-up: non-finite state {where}"
        return None

    def unit_positions(self) -> NDArray[np.float64]:
        """Each cube's centre, shape (n_units, 3), MuJoCo axes (z up); a copy."""
        return self.data.xpos[self._body_ids].copy()

    def _read_observations(self, clock: float) -> NDArray[np.float64]:
        mujoco.mj_forward(self.model, self.data)  # mj_step leaves xpos/cvel one step behind qpos
        ids = self._body_ids
        angular = self.data.cvel[ids, :3]
        offset = self.data.xpos[ids] - self.data.subtree_com[self.model.body_rootid[ids]]
        linear = self.data.cvel[ids, 3:] + np.cross(angular, offset)
        obs = np.empty((len(ids), OBS_SIZE))
        obs[:, ORIENTATION] = self.data.xquat[ids]
        obs[:, POSITION] = self.data.xpos[ids]
        obs[:, LINEAR_VELOCITY] = linear
        obs[:, ANGULAR_VELOCITY] = angular
        obs[:, CLOCK_INDEX] = clock
        return obs

    def _observation_dict(self) -> dict[str, NDArray[np.float64]]:
        return {a: self._observations[self._index[a]].copy() for a in self.agents}

    def _render_human(self) -> None:
        if self.render_mode != "human":
            return
        if self._viewer is None:
            self._viewer = HumanViewer(self.model, self.data)
        self._viewer.sync()
