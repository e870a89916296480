"""The physics engine behind :class:`~selfex_marl.envs.creature.CreatureEnv`: what the
environment asks of one (``envs/engines.py`` builds the one ``CreatureConfig.engine`` names).

The environment owns everything PettingZoo sees (agents, spaces, the clock, actions,
rewards, infos, energy and ΔS); an engine owns the bodies. It builds the creature and
its arena from a :class:`~selfex_marl.config.CreatureConfig`, puts the chain at a start,
runs one clock phase of physics under given forces, and reads back poses, velocities
and wall contacts, all in MuJoCo's world axes (z up; ``envs/frames.py``) and with
``(w, x, y, z)`` quaternions, whatever the engine's own conventions.

Two engines: ``"mujoco"`` (``envs/mujoco_engine.py``, soft contacts solved as a convex
optimisation; the default) and ``"bullet"`` (``envs/bullet_engine.py``, PyBullet: hard
contacts and sequential impulses, the family of the paper's jinngine). Each refuses a
field it does not read (:data:`~selfex_marl.config.MUJOCO_FIELDS`,
:data:`~selfex_marl.config.BULLET_FIELDS`).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np
from numpy.typing import NDArray

from selfex_marl.envs.starts import StartCondition

SubstepHook = Callable[[float], None]
"""Called inside a phase with the simulated time (s); see ``CreatureEnv.set_substep_hook``."""


@dataclass(frozen=True)
class SceneBox:
    """One static or cube box of the scene, for a recording (``telemetry/scene.py``)."""

    name: str
    half_size: tuple[float, float, float]
    centre: tuple[float, float, float]
    """In the world for the arena's boxes, in the cube's own frame for a cube's."""
    quaternion: tuple[float, float, float, float]
    """``(w, x, y, z)``."""
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Kinematics:
    """Every cube's state after a phase, MuJoCo's world axes: ``(n, 3)`` or ``(n, 4)`` arrays."""

    positions: NDArray[np.float64]
    quaternions: NDArray[np.float64]
    """``(w, x, y, z)``."""
    linear: NDArray[np.float64]
    """The centre's velocity."""
    angular: NDArray[np.float64]


class Engine(abc.ABC):
    """One creature in one engine's world. An engine holds no reference to an agent."""

    name: ClassVar[str]
    """The ``CreatureConfig.engine`` value it implements."""

    @abc.abstractmethod
    def reset(self, start: StartCondition) -> None:
        """Puts the chain at rest at ``start``, time 0 (``start.cube_yaws``: none or one per cube)."""

    @property
    @abc.abstractmethod
    def time(self) -> float:
        """Simulated time since the last reset (s)."""

    @abc.abstractmethod
    def run_phase(self, forces: NDArray[np.float64], perturbation: tuple[int, NDArray[np.float64]] | None,
                  hook: SubstepHook | None, every: int) -> str | None:
        """Runs one clock phase (``config.steps_per_phase`` steps) under ``forces``.

        Args:
            forces: ``(n, 3)``, each cube's force in its own frame on the paper's X, Y, Z
                axes, in units of ``force_scale`` newtons, held the whole phase.
            perturbation: ``(unit, impulse)``: an angular impulse (world frame, N·m·s)
                on that cube over the phase's first step; None: none.
            hook: called every ``every`` steps inside the phase (not at its end).

        Returns:
            None, or why the physics blew up (``"physics blow-up: ..."``); the state is
            then not to be trusted.
        """

    @abc.abstractmethod
    def kinematics(self) -> Kinematics:
        """Every cube's pose and velocity now (copies)."""

    @abc.abstractmethod
    def poses(self, *, refresh: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Each cube's centre ``(n, 3)``, its quaternion ``(n, 4)`` and the creature's centre
        of mass ``(3,)`` (copies). ``refresh``: inside a phase, bring derived quantities
        up to date first (MuJoCo's are a step behind its state); the state is unchanged."""

    @abc.abstractmethod
    def wall_contacts(self) -> tuple[int, frozenset[tuple[int, int]]]:
        """The number of cube-wall contacts now and the ``(unit index, wall index)`` pairs
        touching (walls indexed as ``creature_model.WALLS``)."""

    @abc.abstractmethod
    def scene(self) -> list[SceneBox]:
        """The floor (as a thin slab below z = 0), the walls and every cube's box, named as
        in ``creature_model`` (``floor``, ``wall_*``, ``unit_i``)."""

    @abc.abstractmethod
    def render(self) -> NDArray[np.uint8]:
        """An ``H x W x 3`` frame from a camera that follows the chain (``envs/rendering.py``)."""

    def render_human(self, fps: float) -> None:
        """Shows the current state in a window (``render_mode="human"``)."""
        raise ValueError(f"render_mode='human' is not available with engine={self.name!r}; use 'rgb_array'")

    @abc.abstractmethod
    def close(self) -> None:
        """Frees the engine's resources (renderer, viewer, the engine's own world)."""
