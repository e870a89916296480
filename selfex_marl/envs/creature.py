"""The chain-of-cubes creature as a PettingZoo ``ParallelEnv``: :class:`CreatureEnv`, whose
docstring (``help(CreatureEnv)``) gives its agents, observations, actions, rewards, infos
and episode end; docs/environment.md has the same as tables, with the paper's words.
"""

from __future__ import annotations

import reprlib
from typing import Any, Mapping

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature_model import unit_name
from selfex_marl.envs.engine import Engine, SubstepHook
from selfex_marl.envs.engines import make_engine
from selfex_marl.envs.frames import ground_xz
from selfex_marl.envs.starts import PLAIN_START, StartCondition, draw_start
from selfex_marl.observation import (
    ANGULAR_VELOCITY,
    ANGULAR_VELOCITY_LIMIT,
    CLOCK_INDEX,
    CLOCK_VALUES,
    LINEAR_VELOCITY,
    LINEAR_VELOCITY_LIMIT,
    NEIGHBOUR_ORIENTATION,
    NEIGHBOUR_POSITION,
    NEIGHBOUR_PRESENT,
    NEIGHBOUR_SIZE,
    OBS_SIZE,
    FORCE,
    ORIENTATION,
    PHASES,
    POSITION,
    action_size,
    neighbour_slot,
    observation_size,
    sent_slot,
)

class CreatureEnv(ParallelEnv):
    """A chain of cubes on a walled floor; one PettingZoo agent per cube.

    Agents
        ``unit_0`` ... ``unit_{n-1}``, one per cube, ``unit_0`` at one end of the chain.

    Step
        One ``step()`` is one clock phase: ``t_eval / 2`` seconds of physics. Phases
        alternate P, N, P, N, ...; an interval (the paper's time interval ``T_eval``) is
        one P step followed by one N step. The clock is the only variable every agent shares.

    Start (:meth:`reset`)
        The paper's plain start, the chain at rest and straight along x in the middle of
        the arena; with ``config.reset_noise_scale > 0`` a start drawn from the seed
        (:func:`~selfex_marl.envs.starts.draw_start`); or ``options["start"]``.

    Observation (per agent, ``float64``, shape ``(14 + 16 k + 2 w,)`` for
    ``k = config.observe_neighbours`` and ``w = config.message_width``, both 0 by
    default), within finite bounds
    (:func:`observation_bounds`) and clipped to them; world axes are MuJoCo's (z up; the
    paper's ground plane XZ is MuJoCo's xy, see :mod:`selfex_marl.envs.frames`):

        ======  ==========================================================
        index   content
        ======  ==========================================================
        0-3     the cube's orientation quaternion ``(w, x, y, z)``, world frame
        4-6     its centre, world frame
        7-9     its linear velocity, world frame
        10-12   its angular velocity, world frame
        13      clock for the coming step: +1 = phase P, -1 = phase N
        14-     ``2 k`` neighbour slots of 8, hop by hop, the neighbour towards
                ``unit_0`` first (:func:`~selfex_marl.observation.neighbour_slot`):
                its centre relative to the cube's (3) and its orientation (4, ``w >= 0``),
                both in the cube's own frame, then 1 (it exists) or 0 (past the
                chain's end: the whole slot is 0)
        last    ``2 w`` floats: the message the neighbour towards ``unit_0``
        2w      sent this cube in the step before, then the other neighbour's
                (:func:`~selfex_marl.observation.received_slot`; zeros at a
                chain end and after a reset)
        ======  ==========================================================

    Action (per agent): ``Box(-1, 1, (3 + 2 w,), float32)``: first the force at the
    cube's centre in its own frame, with the paper's labels: X along the chain, Y up at
    rest, Z = X × Y. An L1 norm ``|mx|+|my|+|mz|`` above 1 is scaled down to 1 (the
    paper's ``M_g <= 1``). A force of 1 is ``force_scale`` newtons. Then, with the
    channel on, ``w`` floats to the neighbour towards ``unit_0`` and ``w`` to the other
    one (:func:`~selfex_marl.observation.sent_slot`), clipped to [-1, 1]; a message past
    a chain end goes nowhere. The environment delivers each only to that neighbour:
    the chain is the channel's one topology. Messages cost no energy.

    Reward (per agent): eq. 1(b)'s fitness of the interval, ``ΔS / (1 + EnC)``, paid at
    the interval's N step (0 at a P step): ``ΔS`` the cube's displacement over the
    interval (``config.reward``: ``"paper"``, Euclidean; ``"planar"``, on the ground
    plane), ``EnC`` its energy over the interval (P + N, in [0, 2]).

    Infos (per agent; empty after ``reset``): ``phase`` ("P"/"N") and ``interval`` of the
    step just taken, ``energy`` (the L1 norm of the force applied this phase) and
    ``applied_force``; with the channel on, ``message_sent`` (the ``2 w`` floats sent this
    step, after clipping; the receivers read them in their next observation); after each N step also ``delta_s`` (the paper's Euclidean ΔS of the
    interval, whatever ``reward`` says) and ``interval_energy`` (P + N); ``perturbation``
    (the angular impulse, world frame, N·m·s) when one hit the cube; after a blow-up only
    ``phase``, ``interval`` and ``physics_error``.

    Episode end: no termination. Truncation after ``max_cycles`` steps (default
    ``2 * max_intervals``), or at once when the physics blows up (MuJoCo warned of a bad
    position, velocity or acceleration; Bullet gave a cube an absurd speed; or the state
    is not finite): then reward 0, ``physics_error`` in every info, and the last finite
    observations.

    :meth:`state` is every cube's first 13 entries (no neighbours), then the clock.

    Physics: ``config.engine``, MuJoCo (default) or Bullet, behind :attr:`engine`
    (``envs/engine.py``); :attr:`model` and :attr:`data` are MuJoCo's own.
    """

    metadata = {"name": "creature_v0", "render_modes": ["human", "rgb_array"], "render_fps": 1.0}
    """``render_fps`` is set per env to one frame per step at simulated speed: ``2 / t_eval``."""

    def __init__(self, config: CreatureConfig | None = None, render_mode: str | None = None,
                 max_cycles: int | None = None) -> None:
        """Builds the creature.

        Args:
            config: the creature, its world and the episode; the defaults if None.
            render_mode: ``"rgb_array"``, ``"human"`` or None.
            max_cycles: PettingZoo's episode length in cycles, one cycle being one
                ``step()`` (one clock phase); truncation after that many. None: the
                config's ``max_intervals`` (``2 * max_intervals`` cycles).

        Raises:
            ValueError: an unknown ``render_mode`` (``"human"`` needs MuJoCo) or a
                ``max_cycles`` that is not a positive int.
            EngineMissing: ``config.engine``'s package is not installed.
        """
        self.config = config if config is not None else CreatureConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is invalid; use one of {self.metadata['render_modes']} or None")
        if max_cycles is not None and (isinstance(max_cycles, bool) or not isinstance(max_cycles, int) or max_cycles < 1):
            raise ValueError(f"max_cycles={max_cycles!r} is invalid: must be a positive int or None")
        self.max_cycles = max_cycles if max_cycles is not None else 2 * self.config.max_intervals
        self.metadata = {**self.metadata, "render_fps": 1.0 / (self.config.t_eval / 2)}
        self.render_mode = render_mode
        if render_mode == "human" and self.config.engine != "mujoco":
            raise ValueError(f"render_mode='human' needs engine='mujoco' (its viewer); "
                             f"engine={self.config.engine!r} renders 'rgb_array' frames only")
        self.engine: Engine = make_engine(self.config)
        """The physics (``envs/engine.py``): ``config.engine`` names it."""
        n = self.config.n_units
        self.possible_agents = [unit_name(i) for i in range(n)]
        self.agents: list[str] = []
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self._obs_low, self._obs_high = observation_bounds(self.config)
        self._observation_space = spaces.Box(self._obs_low, self._obs_high, dtype=np.float64)
        self._action_space = spaces.Box(-1.0, 1.0, (action_size(self.config.message_width),), dtype=np.float32)
        self.observation_spaces = {a: self._observation_space for a in self.possible_agents}
        self.action_spaces = {a: self._action_space for a in self.possible_agents}
        self.state_space = spaces.Box(
            np.append(np.tile(self._obs_low[:CLOCK_INDEX], n), -1.0),
            np.append(np.tile(self._obs_high[:CLOCK_INDEX], n), 1.0), dtype=np.float64,
        )
        self.np_random = np.random.default_rng()
        self._step_count = 0
        self.start = PLAIN_START
        """Where the current episode started (:meth:`reset`)."""
        self._observations = np.zeros((n, observation_size(self.config.observe_neighbours, self.config.message_width)))
        self._heard = np.zeros((n, 2 * self.config.message_width))
        """What each cube heard from its two neighbours in the last step (the observation's tail)."""
        self._interval_start = np.zeros((n, 3))
        self._phase_energy = np.zeros(n)
        self._substep_hook: SubstepHook | None = None
        self._substep_every = 1

    # -- PettingZoo API -------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        """Returns the (shared) observation space of ``agent``."""
        self._agent_index(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        """Returns the (shared) action space of ``agent``."""
        self._agent_index(agent)
        return self._action_space

    def reset(self, seed: int | None = None, options: Mapping[str, Any] | None = None):
        """Puts the chain at rest at its start: the plain one, straight along x in the middle
        of the arena, unless ``config.reset_noise_scale`` draws a jittered one or
        ``options["start"]`` gives one. The start is kept in :attr:`start`.

        Args:
            seed: seeds the generator used for the start's jitter and the perturbations.
                Without one, the generator goes on from where it was (Gymnasium's
                convention): ``reset(seed=0)`` then ``reset()`` gives the same two
                episodes every time.
            options: ``{"start": StartCondition}`` starts there, whatever
                ``reset_noise_scale`` says (nothing is drawn; ``PLAIN_START`` is the
                paper's start). Other keys are ignored, as PettingZoo's API test expects.

        Returns:
            ``(observations, infos)``, as PettingZoo specifies.

        Raises:
            ValueError: ``options["start"]`` is not a ``StartCondition`` with no
                ``cube_yaws`` or one per cube. Raised before anything changes.
        """
        start = self._start_option(options)
        if seed is not None:  # Gymnasium's convention: without a seed the stream goes on
            self.np_random = np.random.default_rng(seed)
        if start is None:
            scale = self.config.reset_noise_scale
            start = draw_start(self.np_random, self.config.n_units, scale) if scale > 0 else PLAIN_START
        self.start = start
        self.engine.reset(start)
        self.agents = list(self.possible_agents)
        self._step_count = 0
        self._heard[:] = 0.0
        self._observations = self._read_observations(CLOCK_VALUES[0])
        self._interval_start = self.unit_positions()
        self._phase_energy = np.zeros(self.config.n_units)
        self._render_human()
        return self._observation_dict(), {a: {} for a in self.agents}

    def step(self, actions: Mapping[str, Any]):
        """Applies one force per agent for one clock phase (see the class doc).

        Like Gymnasium's MuJoCo environments: simulate, observe, reward, info; a physics
        blow-up takes its own path (:meth:`_blow_up`).

        Raises:
            ValueError: an action is not finite, of the wrong shape or not numeric, for an
                unknown agent, or a live agent has none. Raised before anything is applied.
            RuntimeError: the episode is over (call ``reset``).

        An exception inside the physics (``KeyboardInterrupt`` between two chunks, see
        ``MujocoEngine``'s chunks) ends the episode too: the next ``step`` asks for a ``reset``.
        """
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        forces, messages = self._validated_actions(actions)
        phase, interval = self._step_count % 2, self._step_count // 2
        try:
            perturbations, error = self._simulate(forces)
        except BaseException:  # e.g. Ctrl-C between two chunks: the phase is half run
            self.agents = []
            raise
        self._step_count += 1
        if error is not None:
            return self._blow_up(error, phase, interval)
        self._deliver(messages)
        self._observations = self._read_observations(self.clock)
        end = self.unit_positions()
        energy = np.abs(forces).sum(axis=1)
        rewards = self._rewards(phase, end, energy)
        infos = self._infos(phase, interval, forces, energy, end, perturbations, messages)
        if phase == 1:
            self._interval_start = end
        self._phase_energy = energy
        time_up = self._step_count >= self.max_cycles
        truncations = {a: time_up for a in self.agents}
        terminations = {a: False for a in self.agents}
        observations = self._observation_dict()
        if time_up:
            self.agents = []
        self._render_human()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> NDArray[np.float64]:
        """Returns the whole creature: every cube's observation without the clock, then the clock."""
        return np.concatenate([self._observations[:, :CLOCK_INDEX].ravel(), self._observations[:1, CLOCK_INDEX]])

    def render(self) -> NDArray[np.uint8] | None:
        """Returns an HxWx3 ``uint8`` frame in ``rgb_array`` mode; syncs the viewer in ``human`` mode."""
        if self.render_mode == "rgb_array":
            return self.engine.render()
        if self.render_mode == "human":
            self._render_human()
        return None

    def close(self) -> None:
        """Releases the renderer, the viewer and the engine's own resources."""
        self.engine.close()

    @property
    def model(self):
        """MuJoCo's ``MjModel`` of the creature (``engine="mujoco"`` only)."""
        return self._mujoco().model

    @property
    def data(self):
        """MuJoCo's ``MjData`` of the creature (``engine="mujoco"`` only)."""
        return self._mujoco().data

    def _mujoco(self):
        if self.engine.name != "mujoco":
            raise AttributeError(f"engine={self.engine.name!r} has no MuJoCo model or data; "
                                 "read the creature through env.engine (envs/engine.py)")
        return self.engine

    @property
    def sim_time(self) -> float:
        """Simulated time since the last reset (s)."""
        return self.engine.time

    def set_substep_hook(self, hook: SubstepHook | None, every: int = 1) -> None:
        """Calls ``hook(time)`` every ``every`` physics steps inside each phase, with the
        simulated time, e.g. to log poses (:meth:`unit_poses` with ``refresh=True``).

        The physics is unchanged: a phase runs the same steps. A hook must not change the
        state. ``None`` removes the hook.

        Raises:
            ValueError: ``every`` is not a positive int.
        """
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a positive int, got {every!r}")
        self._substep_hook, self._substep_every = hook, every

    # -- helpers ----------------------------------------------------------------------

    @property
    def steps(self) -> int:
        """Steps (clock phases) run since the last reset: the one step counter."""
        return self._step_count

    @property
    def interval(self) -> int:
        """Index of the interval the next step belongs to."""
        return self._step_count // 2

    @property
    def phase(self) -> int:
        """The phase of the next step: 0 (P) or 1 (N)."""
        return self._step_count % 2

    @property
    def clock(self) -> float:
        """The clock for the next step: +1 (P) or -1 (N)."""
        return CLOCK_VALUES[self._step_count % 2]

    def _agent_index(self, agent: str) -> int:
        try:
            return self._index[agent]
        except (KeyError, TypeError):
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents[0]}..{self.possible_agents[-1]}") from None

    def _start_option(self, options: Mapping[str, Any] | None) -> StartCondition | None:
        """The start ``options`` asks for, or None; raises ValueError if it is not one for this chain."""
        start = (options or {}).get("start")
        n = self.config.n_units
        if start is not None and (not isinstance(start, StartCondition) or len(start.cube_yaws) not in (0, n)):
            raise ValueError(f"options['start'] must be a StartCondition with 0 or {n} cube_yaws, got {start!r}")
        return start

    def _validated_actions(self, actions: Mapping[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Checks every action and returns the forces (n, 3) to apply, L1-limited to 1, and
        the messages (n, 2 w) to deliver, clipped to [-1, 1]."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a mapping from agent id to action, got {type(actions).__name__}")
        size = action_size(self.config.message_width)
        vectors = np.zeros((self.config.n_units, size))
        for agent, action in actions.items():
            i = self._agent_index(agent)
            if agent not in self.agents:
                raise ValueError(f"agent {agent!r} is not live in this episode")
            vectors[i] = _real_vector(agent, action, size)
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        return limit_l1(vectors[:, FORCE]), np.clip(vectors[:, FORCE.stop:], -1.0, 1.0)

    def _deliver(self, messages: NDArray[np.float64]) -> None:
        """Each cube hears what its chain neighbours sent it this step (the channel's only topology)."""
        w = self.config.message_width
        if not w:
            return
        to_lower, to_upper = (messages[:, slot.start - FORCE.stop:slot.stop - FORCE.stop]  # the action's, less the force
                              for slot in (sent_slot(-1, w), sent_slot(+1, w)))
        self._heard[:] = 0.0
        self._heard[1:, :w] = to_upper[:-1]  # from the neighbour towards unit_0, what it sent up
        self._heard[:-1, w:] = to_lower[1:]  # from the other neighbour, what it sent down


    def _rewards(self, phase: int, end: NDArray[np.float64], energy: NDArray[np.float64]) -> dict[str, float]:
        """Each agent's eq. 1(b) fitness of the interval, ``ΔS / (1 + EnC)``, paid at its N step; 0 at a P step.

        ``ΔS`` from the interval's start to its end, as ``config.reward`` says (Euclidean or
        on the ground plane), ``EnC`` the unit's energy over the interval (P + N).
        """
        if phase == 0:
            return {a: 0.0 for a in self.agents}
        start = self._interval_start
        if self.config.reward == "planar":  # ground-plane displacement: lifting off earns nothing
            moved = np.linalg.norm(ground_xz(end) - ground_xz(start), axis=1)
        else:  # "paper": the Euclidean ΔS
            moved = np.linalg.norm(end - start, axis=1)
        fitness = moved / (1.0 + self._phase_energy + energy)  # eq. 1(b), over the interval
        return {a: float(fitness[self._index[a]]) for a in self.agents}

    def _infos(self, phase: int, interval: int, forces: NDArray[np.float64], energy: NDArray[np.float64],
               end: NDArray[np.float64], perturbations: dict[int, NDArray[np.float64]],
               messages: NDArray[np.float64]) -> dict[str, dict[str, Any]]:
        """Each agent's info for the step just taken (see the class doc)."""
        interval_done = phase == 1
        delta_s = np.linalg.norm(end - self._interval_start, axis=1) if interval_done else None
        infos = {}
        for agent in self.agents:
            i = self._index[agent]
            info = {
                "phase": PHASES[phase], "interval": interval, "energy": float(energy[i]),
                "applied_force": forces[i].copy(),
            }
            if self.config.message_width:
                info["message_sent"] = messages[i].copy()
            if interval_done:
                info["delta_s"] = float(delta_s[i])
                info["interval_energy"] = float(self._phase_energy[i] + energy[i])
            if i in perturbations:
                info["perturbation"] = perturbations[i]
            infos[agent] = info
        return infos

    def _blow_up(self, error: str, phase: int, interval: int):
        """Ends the episode after a physics blow-up: truncation, reward 0, the last finite observations."""
        agents, self.agents = self.agents, []
        observations = {a: self._observations[self._index[a]].copy() for a in agents}
        rewards = {a: 0.0 for a in agents}
        terminations = {a: False for a in agents}
        truncations = {a: True for a in agents}
        infos = {a: {"phase": PHASES[phase], "interval": interval, "physics_error": error} for a in agents}
        self._render_human()
        return observations, rewards, terminations, truncations, infos

    def _simulate(self, forces: NDArray[np.float64]) -> tuple[dict[int, NDArray[np.float64]], str | None]:
        """Applies ``forces`` for one phase of physics; returns the perturbations applied (by
        unit index) and the blow-up, if any."""
        cfg = self.config
        perturbations = {}
        if cfg.perturbation_probability > 0.0 and self.np_random.random() < cfg.perturbation_probability:
            unit = int(self.np_random.integers(cfg.n_units))
            direction = self.np_random.normal(size=3)
            perturbations[unit] = cfg.perturbation_strength * direction / np.linalg.norm(direction)
        hit = next(iter(perturbations.items()), None)
        return perturbations, self.engine.run_phase(forces, hit, self._substep_hook, self._substep_every)

    def unit_positions(self) -> NDArray[np.float64]:
        """Each cube's centre, shape (n_units, 3), MuJoCo axes (z up); a copy."""
        return self.engine.poses()[0]

    def unit_poses(self, *, refresh: bool = False) -> tuple[NDArray[np.float64], ...]:
        """Each cube's centre (n_units, 3) and orientation (n_units, 4; w, x, y, z), and the
        creature's centre of mass (3,), MuJoCo axes; copies.

        Args:
            refresh: bring the derived quantities up to date first, as a substep hook
                must (MuJoCo's ``mj_step`` leaves them one step behind). The state is unchanged.
        """
        return self.engine.poses(refresh=refresh)

    def _read_observations(self, clock: float) -> NDArray[np.float64]:
        now = self.engine.kinematics()
        obs = np.empty((self.config.n_units, len(self._obs_low)))
        obs[:, ORIENTATION] = now.quaternions
        obs[:, POSITION] = now.positions
        obs[:, LINEAR_VELOCITY] = now.linear
        obs[:, ANGULAR_VELOCITY] = now.angular
        obs[:, CLOCK_INDEX] = clock
        neighbours_end = observation_size(self.config.observe_neighbours)
        obs[:, OBS_SIZE:neighbours_end] = neighbour_poses(
            now.positions, now.quaternions, self.config.observe_neighbours,
        ).reshape(self.config.n_units, -1)
        obs[:, neighbours_end:] = self._heard
        return np.clip(obs, self._obs_low, self._obs_high, out=obs)  # within the documented bounds

    def _observation_dict(self) -> dict[str, NDArray[np.float64]]:
        return {a: self._observations[self._index[a]].copy() for a in self.agents}

    def _render_human(self) -> None:
        if self.render_mode == "human":
            self.engine.render_human(self.metadata["render_fps"])


def _real_vector(agent: str, action: Any, size: int = 3) -> NDArray[np.float64]:
    """Returns ``action`` as a finite float64 vector of shape (size,), or raises naming ``agent``.

    Only booleans, integers and floats are accepted: a complex, string or object array is
    refused rather than cast (a cast would drop an imaginary part or parse text).
    """
    try:
        array = np.asarray(action)
    except Exception as exc:  # noqa: BLE001 - any failure to make an array is the caller's bad input
        raise ValueError(f"action for {agent!r} is not an array of numbers: {exc}") from None
    if array.dtype.kind not in "biuf":
        raise ValueError(f"action for {agent!r} must hold real numbers (bool, int or float), "
                         f"got dtype {array.dtype}: {reprlib.repr(action)}")
    if array.shape != (size,):
        channel = f" (the force, then 2 x {(size - 3) // 2} message floats)" if size > 3 else ""
        raise ValueError(f"action for {agent!r} has shape {array.shape}; expected ({size},){channel}")
    with np.errstate(over="ignore"):  # a float128 beyond float64's range becomes inf: refused below
        vector = array.astype(np.float64)
    if not np.all(np.isfinite(vector)):
        raise ValueError(f"action for {agent!r} is not finite: {array.tolist()}")
    return vector


def limit_l1(forces: NDArray[np.float64]) -> NDArray[np.float64]:
    """Scales each force (the last axis, 3 components) whose L1 norm exceeds 1 down to norm 1,
    in place, and returns ``forces`` (the paper's ``M_g <= 1``; pass a copy to keep the input).

    Scale-safe: a row whose norm overflows (``[1e308, 1e308, 0]``) is first divided by
    its largest magnitude, so it keeps its direction instead of becoming zero. The
    result's norm is 1 to within rounding (at most a few ulps above).
    """
    rows = forces.reshape(-1, 3)  # a view: the scaling below is in place
    _limit_rows(rows)
    return forces


def _limit_rows(forces: NDArray[np.float64]) -> None:
    with np.errstate(over="ignore"):
        norm = np.abs(forces).sum(axis=1)
    huge = ~np.isfinite(norm)
    if np.any(huge):
        forces[huge] /= np.abs(forces[huge]).max(axis=1, keepdims=True)
        norm[huge] = np.abs(forces[huge]).sum(axis=1)
    over = norm > 1.0
    forces[over] /= norm[over, None]  # the paper's M_g <= 1


def neighbour_poses(positions: NDArray[np.float64], quaternions: NDArray[np.float64],
                    hops: int) -> NDArray[np.float64]:
    """Each cube's neighbours up to ``hops`` away in the cube's frame: shape (n, 2 hops,
    :data:`NEIGHBOUR_SIZE`), slots in :func:`neighbour_slot`'s order, all 0 past the chain's ends.

    Args:
        positions: the cubes' centres (n, 3), world frame.
        quaternions: their orientations (n, 4; w, x, y, z), world frame.
    """
    n = len(positions)
    out = np.zeros((n, 2 * hops, NEIGHBOUR_SIZE))
    for hop in range(1, hops + 1):
        for side in (-1, 1):
            cube = np.arange(hop, n) if side < 0 else np.arange(n - hop)
            other = cube + side * hop
            w, u = quaternions[cube, :1], -quaternions[cube, 1:]  # conj(q_cube): world to cube frame
            d = positions[other] - positions[cube]
            t = 2 * np.cross(u, d)
            w2, u2 = quaternions[other, :1], quaternions[other, 1:]
            relative = np.hstack([  # conj(q_cube) * q_other
                w * w2 - np.sum(u * u2, axis=1, keepdims=True), w * u2 + w2 * u + np.cross(u, u2),
            ])
            slot = np.zeros((len(cube), NEIGHBOUR_SIZE))
            slot[:, NEIGHBOUR_POSITION] = d + w * t + np.cross(u, t)  # d rotated by conj(q_cube)
            slot[:, NEIGHBOUR_ORIENTATION] = np.where(relative[:, :1] < 0, -relative, relative)
            slot[:, NEIGHBOUR_PRESENT] = 1.0
            out[cube, (neighbour_slot(hop, side).start - OBS_SIZE) // NEIGHBOUR_SIZE] = slot
    return out


def observation_bounds(physics: CreatureConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The observation space's finite bounds (low, high); observations are clipped to them.

    Quaternion and clock in [-1, 1]; each position coordinate within ``arena_half``
    plus the chain's length (inside the walls, or standing up, it never gets there);
    velocities within :data:`LINEAR_VELOCITY_LIMIT` cube edges per second and
    :data:`ANGULAR_VELOCITY_LIMIT` rad/s. A neighbour ``k`` hops away: each coordinate
    within ``k`` times the distance of two neighbours' centres (``cube_edge + gap``), plus
    a gap for the links' give; its quaternion in [-1, 1], its presence flag in [0, 1]. A
    message heard in [-1, 1].
    """
    reach = physics.arena_half + physics.n_units * (physics.cube_edge + physics.gap)
    high = np.empty(observation_size(physics.observe_neighbours, physics.message_width))
    high[ORIENTATION] = 1.0
    high[POSITION] = reach
    high[LINEAR_VELOCITY] = LINEAR_VELOCITY_LIMIT * physics.cube_edge
    high[ANGULAR_VELOCITY] = ANGULAR_VELOCITY_LIMIT
    high[CLOCK_INDEX] = 1.0
    for hop in range(1, physics.observe_neighbours + 1):
        for side in (-1, 1):
            slot = high[neighbour_slot(hop, side)]  # a view
            slot[:] = 1.0  # orientation and presence
            slot[NEIGHBOUR_POSITION] = hop * (physics.cube_edge + physics.gap) + physics.gap
    high[observation_size(physics.observe_neighbours):] = 1.0  # what the neighbours said, clipped to [-1, 1]
    low = -high
    low[OBS_SIZE + NEIGHBOUR_PRESENT:observation_size(physics.observe_neighbours):NEIGHBOUR_SIZE] = 0.0
    return low, high
