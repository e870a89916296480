"""Frozen configuration of the creature and its world, with validation.

Lengths are in cube edges (``cube_edge`` defaults to 1), masses in kg, times in s.
The physics constants the paper does not give (it used jinngine) are named fields; the
five marked *calibrated* come from ``selfex calibrate`` (``docs/calibration.md``), which
scores them over several starting conditions, so they are a region rather than a point
and are given to the precision that matters (two or three digits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


MAX_T_EVAL = 3600.0
"""The longest clock period accepted (s): an hour of simulated time per interval, at most
``3600 / 2 / 1e-5`` physics steps a phase (the smallest timestep), so that no config runs
without end."""
REWARDS = ("paper", "planar")
"""The env's reward choices: see :attr:`CreatureConfig.reward`."""


class ConfigError(ValueError):
    """An invalid configuration value; the message names the field."""


def _check(condition: bool, name: str, value: object, requirement: str) -> None:
    if not condition:
        raise ConfigError(f"{name}={value!r} is invalid: {requirement}")


def check_fields(config: object, rules: dict[str, tuple[str, object, object]]) -> None:
    """Validates numeric fields of a dataclass against ``(kind, low, high)`` rules.

    ``kind`` is ``"int"`` or ``"float"``; ``low``/``high`` are inclusive bounds or None
    (a value out of two bounds is told the whole range).
    Booleans are never accepted as numbers, and floats must be finite.

    Raises:
        ConfigError: naming the first field that breaks its rule.
    """
    for name, (kind, low, high) in rules.items():
        value = getattr(config, name)
        if kind == "int":
            _check(isinstance(value, int) and not isinstance(value, bool), name, value, "must be an int")
        else:
            _check(
                isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
                name, value, "must be a finite number",
            )
        both = f"must be in [{low}, {high}]" if low is not None and high is not None else None
        if low is not None:
            _check(value >= low, name, value, both or f"must be >= {low}")
        if high is not None:
            _check(value <= high, name, value, both or f"must be <= {high}")


@dataclass(frozen=True)
class CreatureConfig:
    """The creature, the arena and the episode. Every field has the project default."""

    n_units: int = 10
    """Number of cubes in the chain (2..100)."""
    cube_edge: float = 1.0
    """Edge length ``a`` of a cube; lengths in the paper are in cube edges."""
    gap_fraction: float = 0.2
    """Gap between neighbouring cubes as a fraction of the edge (paper: one fifth)."""
    cube_mass: float = 1.0
    """Mass of one cube (kg)."""
    friction: float = 1.0
    """Sliding friction coefficient between two cubes. (calibrated)"""
    floor_friction: float = 1.28
    """Sliding friction coefficient of a cube on the floor or a wall (the floor's and walls'
    geoms have the higher MuJoCo ``priority``, so theirs is the one used). (calibrated)"""
    force_scale: float = 21.2
    """Newtons per unit of force magnitude: a pattern force ``+X`` is ``force_scale`` N. (calibrated)"""
    scale_friction: float = 0.0
    """Extra floor friction across the chain, as a coefficient (``envs/scale_friction.py``);
    0 = none, isotropic MuJoCo friction only."""
    joint_damping: float = 2.5
    """Damping of the relative rotation of two neighbours (N·m·s/rad, about; see
    ``creature_model._add_dampers``); 0 = none. (calibrated)"""
    viscosity: float = 2.4
    """Viscosity of the medium (MuJoCo ``option.viscosity``): a drag on every moving cube. (calibrated)"""
    timestep: float = 0.005
    """MuJoCo time step (s)."""
    t_eval: float = 2.0
    """Clock period ``T_eval``: one interval = phase P then phase N, each ``t_eval/2``."""
    arena_size: float | None = None
    """Side of the square arena, inside the walls; ``None`` (default) grows it with the
    creature: ``max(40, 4 n_units)`` cube edges (:attr:`arena_side`), so 40 edges for the
    paper's 10 cubes and always 10/3 times the chain's length or more. (choice: the paper
    gives none)"""
    wall_height: float = 2.0
    """Height of the four walls (cube edges)."""
    max_intervals: int = 50
    """Episode length in intervals; reaching it is a truncation, never a termination."""
    perturbation_probability: float = 0.0
    """Probability, per clock phase, of an angular impulse on one random unit (0 = off)."""
    perturbation_strength: float = 2.0
    """Magnitude of a perturbation's angular impulse (N·m·s)."""
    reward: str = "paper"
    """The env's reward, eq. 1(b)'s ``ΔS / (1 + EnC)`` of each interval, with ``ΔS`` either
    ``"paper"``: the Euclidean displacement (the paper's ΔS, Table 2's metric), or
    ``"planar"``: the displacement on the ground plane, so lifting off earns nothing
    (for learners: see docs/environment.md). ``info["delta_s"]`` is always the paper's."""
    observe_neighbours: int = 0
    """How many hops of neighbours each cube observes besides itself (0..n_units-1): for
    each hop ``k``, the pose of cube ``i - k`` and of cube ``i + k`` relative to cube ``i``,
    in its own frame, zeros and a presence flag of 0 past the chain's ends
    (``selfex_marl.observation``). 0 (default, the paper's): only the cube itself."""
    reset_noise_scale: float = 0.0
    """How far a ``reset`` moves the start from the plain straight chain, in [0, 1]: each
    jitter of ``envs/starts.py`` (the whole creature's yaw, its shift, each cube's yaw) is
    drawn from the env's seeded generator, uniform within this fraction of its amplitude;
    1 is the calibration's jitter, which always leaves the chain inside the walls.
    0 (default): the paper's plain start."""

    def __post_init__(self) -> None:
        check_fields(self, {
            "n_units": ("int", 2, 100),
            "cube_edge": ("float", 1e-3, None),
            "gap_fraction": ("float", 0.01, 1.0),
            "cube_mass": ("float", 1e-6, None),
            "friction": ("float", 0.0, None),
            "floor_friction": ("float", 0.0, None),
            "scale_friction": ("float", 0.0, 2.0),
            "force_scale": ("float", 0.0, None),
            "joint_damping": ("float", 0.0, None),
            "viscosity": ("float", 0.0, None),
            "timestep": ("float", 1e-5, 0.05),
            "t_eval": ("float", 1e-3, MAX_T_EVAL),
            "wall_height": ("float", 1e-3, None),
            "max_intervals": ("int", 1, None),
            "perturbation_probability": ("float", 0.0, 1.0),
            "perturbation_strength": ("float", 0.0, None),
            "reset_noise_scale": ("float", 0.0, 1.0),
        })
        check_fields(self, {"observe_neighbours": ("int", 0, self.n_units - 1)})  # n_units checked first
        _check(self.reward in REWARDS, "reward", self.reward, f"must be one of {list(REWARDS)}")
        steps = self.t_eval / 2 / self.timestep
        _check(abs(steps - round(steps)) < 1e-6 and round(steps) >= 1, "t_eval", self.t_eval,
               f"t_eval/2 must be a whole number of time steps ({self.timestep} s)")
        if self.arena_size is not None:
            check_fields(self, {"arena_size": ("float", 1e-3, None)})
        length = self.n_units * self.cube_edge * (1 + self.gap_fraction)
        _check(length < self.arena_side - 2 * self.cube_edge, "arena_size", self.arena_size,
               f"must leave room for a chain of length {length:.2f} plus a cube either side")

    @property
    def gap(self) -> float:
        """Gap between neighbouring cubes."""
        return self.cube_edge * self.gap_fraction

    @property
    def arena_side(self) -> float:
        """Side of the square arena inside the walls: ``arena_size``, or the rule of its doc."""
        if self.arena_size is not None:
            return float(self.arena_size)
        return max(40.0, 4.0 * self.n_units) * self.cube_edge

    @property
    def arena_half(self) -> float:
        """Half of :attr:`arena_side`: the walls' inner faces are at ``±arena_half``."""
        return self.arena_side / 2

    @property
    def steps_per_phase(self) -> int:
        """Physics steps in one clock phase (``t_eval/2``)."""
        return round(self.t_eval / 2 / self.timestep)

    @classmethod
    def from_kwargs(cls, **kwargs: object) -> "CreatureConfig":
        """Builds a config from keyword arguments, naming any unknown field."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise ConfigError(f"unknown config field(s) {unknown}; known: {sorted(known)}")
        return cls(**kwargs)  # type: ignore[arg-type]
