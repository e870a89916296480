"""Frozen configuration of the creature and its world, with validation.

Lengths are in cube edges (``cube_edge`` defaults to 1), masses in kg, times in s.
The physics constants the paper does not give (it used jinngine) are named fields; the
five marked *calibrated* come from ``selfex calibrate`` (``docs/calibration.md``), which
scores them over several starting conditions, so they are a region rather than a point
and are given to the precision that matters (two or three digits).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any


MAX_T_EVAL = 3600.0
"""The longest clock period accepted (s): an hour of simulated time per interval, at most
``3600 / 2 / 1e-5`` physics steps a phase (the smallest timestep), so that no config runs
without end."""
REWARDS = ("paper", "planar")
"""The env's reward choices: see :attr:`CreatureConfig.reward`."""
JOINTS = ("ball", "universal", "twist")
"""The joint models between neighbours: see :attr:`CreatureConfig.joint`."""
UNIVERSAL_AXES = ("Z", "Y")
"""The second hinge of a universal joint, a paper axis: see :attr:`CreatureConfig.universal_axis`."""
CONDIMS = (1, 3, 4, 6)
"""MuJoCo's contact dimensionalities: frictionless, sliding, + torsional, + rolling."""
CONES = ("pyramidal", "elliptic")
"""MuJoCo's friction cones."""
INTEGRATORS = ("implicitfast", "Euler", "implicit", "RK4")
"""MuJoCo's integrators, by their MJCF names."""
ENGINES = ("mujoco", "bullet")
"""The physics engines behind the environment: see :attr:`CreatureConfig.engine`."""
BULLET_FIELDS = ("bullet_restitution", "bullet_linear_damping", "bullet_angular_damping", "bullet_solver_iterations")
"""The fields only the Bullet engine reads."""
MUJOCO_FIELDS = ("scale_friction", "bend_limit", "floor_solref", "floor_solimp", "cube_solref", "cube_solimp",
                 "cone", "impratio", "noslip_iterations", "integrator")
"""The fields only the MuJoCo engine reads (Bullet has no soft contacts, tendons or
MuJoCo's solver options; the universal joint is refused apart)."""
MAX_BULLET_FRICTION = 10.0
"""Bullet clamps the product of two bodies' friction coefficients to this."""
MAX_MESSAGE_WIDTH = 64
"""The widest message of the environment's channel, per neighbour."""
MUJOCO_SOLREF = (0.02, 1.0)
"""MuJoCo's default ``solref``: a contact's time constant (s) and damping ratio."""
MUJOCO_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
"""MuJoCo's default ``solimp``: ``(dmin, dmax, width, midpoint, power)``."""


class ConfigError(ValueError):
    """An invalid configuration value; the message names the field."""


def _check(condition: bool, name: str, value: object, requirement: str) -> None:
    if not condition:
        raise ConfigError(f"{name}={value!r} is invalid: {requirement}")


_VECTOR_LENGTHS = {"floor_solref": 2, "cube_solref": 2, "floor_solimp": 5, "cube_solimp": 5}


def _check_vector(config: object, name: str) -> None:
    """Checks a vector field (a sequence of finite numbers of its length) and stores it as a
    tuple of floats, so a list from JSON or ``"0.02,1"`` from the command line compares equal."""
    value, length = getattr(config, name), _VECTOR_LENGTHS[name]
    if isinstance(value, str):
        try:
            value = [float(part) for part in value.split(",")]
        except ValueError:
            _check(False, name, getattr(config, name), f"must be {length} comma-separated numbers")
    ok = isinstance(value, (tuple, list)) and len(value) == length and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    _check(ok, name, getattr(config, name), f"must be {length} finite numbers")
    object.__setattr__(config, name, tuple(float(v) for v in value))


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
    ``envs/links.py``); 0 = none. (calibrated)"""
    viscosity: float = 2.4
    """Viscosity of the medium (MuJoCo ``option.viscosity``): a drag on every moving cube. (calibrated)"""
    timestep: float = 0.005
    """MuJoCo time step (s); the links' ``solref`` time constant is twice it."""
    joint: str = "ball"
    """How neighbours are joined at the middle of their gap (``envs/links.py``): ``"ball"``
    (rotation free about every axis; the faces' collisions limit the bend), ``"twist"``
    (a hinge about the chain axis X only: the literal reading of "complete freedom to
    rotate along the X axis") or ``"universal"`` (a Hooke joint: the twist about the
    previous cube's X, then a hinge about the next cube's :attr:`universal_axis`)."""
    universal_axis: str = "Z"
    """The universal joint's second hinge, a paper axis of the next cube: ``"Z"``
    (horizontal across the chain: the chain bends up and down, as Type1's arch needs,
    and the bend on the ground is locked) or ``"Y"`` (vertical: it bends on the ground
    and cannot arch). Used only with ``joint="universal"``."""
    bend_limit: float | None = None
    """Largest angle between two neighbours' chain axes, in degrees (a tendon limit, on
    a ball or universal joint; refused with the twist joint, which does not bend); ``None`` (default): only the faces' collisions limit it (near
    23° for the paper's gap)."""
    joint_stiffness: float = 0.0
    """Spring of the relative rotation of two neighbours back to the straight chain
    (N·m/rad, about; the damper tendons' stiffness, ``envs/links.py``); 0 = none."""
    floor_solref: tuple[float, float] = MUJOCO_SOLREF
    """MuJoCo ``solref`` of a cube's contacts with the floor and walls: time constant (s,
    at least twice the time step) and damping ratio. MuJoCo's default."""
    floor_solimp: tuple[float, float, float, float, float] = MUJOCO_SOLIMP
    """MuJoCo ``solimp`` of a cube's contacts with the floor and walls: ``(dmin, dmax,
    width, midpoint, power)``; ``dmax`` near 1 is a harder contact. MuJoCo's default."""
    cube_solref: tuple[float, float] = MUJOCO_SOLREF
    """MuJoCo ``solref`` of two cubes' contacts (as :attr:`floor_solref`)."""
    cube_solimp: tuple[float, float, float, float, float] = MUJOCO_SOLIMP
    """MuJoCo ``solimp`` of two cubes' contacts (as :attr:`floor_solimp`)."""
    condim: int = 3
    """Contact dimensionality, every contact: 1 (frictionless), 3 (sliding friction), 4 (+
    torsional), 6 (+ rolling)."""
    torsional_friction: float = 0.005
    """Torsional friction coefficient (used with ``condim`` 4 and 6). MuJoCo's default."""
    rolling_friction: float = 0.0001
    """Rolling friction coefficient (used with ``condim`` 6). MuJoCo's default."""
    cone: str = "pyramidal"
    """MuJoCo's friction cone: ``"pyramidal"`` or ``"elliptic"``."""
    impratio: float = 1.0
    """MuJoCo ``option.impratio``: frictional over normal impedance (above 1: friction
    harder than the normal force; used by elliptic cones)."""
    noslip_iterations: int = 0
    """MuJoCo ``option.noslip_iterations``: a post-solve towards hard Coulomb friction
    (no creep below the friction limit); 0 = off."""
    integrator: str = "implicitfast"
    """MuJoCo's integrator: ``"implicitfast"``, ``"Euler"``, ``"implicit"`` or ``"RK4"``."""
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
    message_width: int = 0
    """The environment's message channel (0..:data:`MAX_MESSAGE_WIDTH`): with ``w > 0``
    each agent's action is its force followed by ``w`` floats to its neighbour towards
    ``unit_0`` and ``w`` to the other one, clipped to [-1, 1], and its next observation
    ends with the ``2 w`` floats its two neighbours sent it in the step before (zeros at a
    chain end and after a reset). Messages cost no energy. 0 (default, the paper's): no
    channel; the cubes of SelfEx and ``learned`` talk on the runner's bus instead."""
    engine: str = "mujoco"
    """The physics engine (``envs/engine.py``): ``"mujoco"`` (soft contacts, a convex
    optimisation) or ``"bullet"`` (PyBullet: hard contacts and sequential impulses, the
    family of the paper's jinngine; the ``bullet`` extra). Each refuses a field it does
    not read set away from its default (:data:`MUJOCO_FIELDS`, :data:`BULLET_FIELDS`)."""
    bullet_restitution: float = 0.0
    """Bullet only: the cubes' restitution (0: contacts do not bounce, as MuJoCo's)."""
    bullet_linear_damping: float = 0.0
    """Bullet only: its linear damping, a fraction of the velocity taken away per second
    (Bullet's own default 0.04 is turned off: the drag is :attr:`viscosity`'s)."""
    bullet_angular_damping: float = 0.0
    """Bullet only: its angular damping (as :attr:`bullet_linear_damping`)."""
    bullet_solver_iterations: int = 50
    """Bullet only: the sequential-impulse solver's iterations per step (Bullet's default)."""
    reset_noise_scale: float = 0.0
    """How far a ``reset`` moves the start from the plain straight chain, in [0, 1]: each
    jitter of ``envs/starts.py`` (the whole creature's yaw, its shift, each cube's yaw) is
    drawn from the env's seeded generator, uniform within this fraction of its amplitude;
    1 is the calibration's jitter, which always leaves the chain inside the walls.
    0 (default): the paper's plain start."""

    def __post_init__(self) -> None:
        for name in ("floor_solref", "floor_solimp", "cube_solref", "cube_solimp"):
            _check_vector(self, name)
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
            "joint_stiffness": ("float", 0.0, None),
            "condim": ("int", 1, 6),
            "torsional_friction": ("float", 0.0, None),
            "rolling_friction": ("float", 0.0, None),
            "impratio": ("float", 1e-3, 1e3),
            "noslip_iterations": ("int", 0, 1000),
            "bullet_restitution": ("float", 0.0, 1.0),
            "bullet_linear_damping": ("float", 0.0, 1.0),
            "bullet_angular_damping": ("float", 0.0, 1.0),
            "bullet_solver_iterations": ("int", 1, 1000),
        })
        for name, choices in (("engine", ENGINES), ("joint", JOINTS), ("universal_axis", UNIVERSAL_AXES), ("condim", CONDIMS),
                              ("cone", CONES), ("integrator", INTEGRATORS)):
            value = getattr(self, name)
            _check(value in choices, name, value, f"must be one of {list(choices)}")
        if self.bend_limit is not None:
            check_fields(self, {"bend_limit": ("float", 1.0, 179.0)})
            _check(self.joint != "twist", "bend_limit", self.bend_limit,
                   "a twist joint does not bend: leave it None with joint='twist'")
        self._check_engine_fields()
        for name in ("floor_solref", "cube_solref"):
            time_constant, damping_ratio = getattr(self, name)
            _check(self.engine != "mujoco" or time_constant >= 2 * self.timestep, name, getattr(self, name),
                   f"its time constant must be >= 2 time steps ({2 * self.timestep} s): MuJoCo would "
                   "silently stiffen a shorter one")
            _check(0 < damping_ratio <= 10, name, getattr(self, name), "its damping ratio must be in (0, 10]")
        for name in ("floor_solimp", "cube_solimp"):
            dmin, dmax, width, midpoint, power = getattr(self, name)
            _check(0 < dmin <= dmax < 1, name, getattr(self, name), "needs 0 < dmin <= dmax < 1")
            _check(width > 0 and 0 < midpoint < 1 and power >= 1, name, getattr(self, name),
                   "needs width > 0, midpoint in (0, 1) and power >= 1")
        check_fields(self, {"observe_neighbours": ("int", 0, self.n_units - 1),  # n_units checked first
                            "message_width": ("int", 0, MAX_MESSAGE_WIDTH)})
        _check(self.reward in REWARDS, "reward", self.reward, f"must be one of {list(REWARDS)}")
        steps = self.t_eval / 2 / self.timestep
        _check(abs(steps - round(steps)) < 1e-6 and round(steps) >= 1, "t_eval", self.t_eval,
               f"t_eval/2 must be a whole number of time steps ({self.timestep} s)")
        if self.arena_size is not None:
            check_fields(self, {"arena_size": ("float", 1e-3, None)})
        length = self.n_units * self.cube_edge * (1 + self.gap_fraction)
        _check(length < self.arena_side - 2 * self.cube_edge, "arena_size", self.arena_size,
               f"must leave room for a chain of length {length:.2f} plus a cube either side")

    def _check_engine_fields(self) -> None:
        """Refuses a field the chosen engine does not read, set away from its default."""
        ignored = BULLET_FIELDS if self.engine == "mujoco" else MUJOCO_FIELDS
        defaults = _field_defaults()
        for name in ignored:
            _check(getattr(self, name) == defaults[name], name, getattr(self, name),
                   f"engine={self.engine!r} does not read it: leave it at {defaults[name]!r}")
        if self.engine != "bullet":
            return
        _check(self.joint != "universal", "joint", self.joint,
               "engine='bullet' has no universal joint (PyBullet's constraints are point-to-point, fixed, "
               "gear and prismatic): use 'ball' or 'twist'")
        for name in ("friction", "floor_friction"):
            _check(getattr(self, name) <= MAX_BULLET_FRICTION, name, getattr(self, name),
                   f"Bullet clamps a contact's friction to {MAX_BULLET_FRICTION}")
        _check(self.friction > 0 or self.floor_friction == 0, "friction", self.friction,
               "Bullet multiplies two bodies' coefficients: cubes without friction make the floor's 0 too")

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


@functools.cache
def _field_defaults() -> dict[str, Any]:
    """:class:`CreatureConfig`'s defaults by field name (read once: a config is built often)."""
    return {f.name: f.default for f in fields(CreatureConfig)}


def default_fields() -> dict[str, Any]:
    """:class:`CreatureConfig`'s defaults as JSON gives them back (a vector as a list), to
    compare with a config read from a result or a study."""
    return json.loads(json.dumps(_field_defaults()))


def settings_changes(stored: Mapping[str, Any], recorded: Mapping[str, Any], config: str = "config") -> list[str]:
    """The keys of a study's settings that differ between the ones it stored and today's.

    ``config`` names the entry that holds a :class:`CreatureConfig`'s fields as JSON gives
    them back; it is compared field by field, and a field the stored one lacks counts as
    unchanged when today's value is its default: a field added to the config since the
    study began, at its default, is the physics the study ran (every new field's default
    keeps the old model, bit for bit). Such a field at another value, or a field the
    stored config has and today's lacks, is a change. Today's settings are compared as
    JSON gives them back (a tuple as a list).
    """
    recorded = json.loads(json.dumps(recorded))
    changed = sorted(k for k in {*stored, *recorded} if k != config and stored.get(k) != recorded.get(k))
    if config in stored or config in recorded:
        old, new = stored.get(config), recorded.get(config)
        if not isinstance(old, Mapping) or not isinstance(new, Mapping):
            return sorted([*changed, config])
        defaults = default_fields()
        if any(k not in new or (old[k] != new[k]) for k in old) or any(
                k not in old and new[k] != defaults.get(k, object()) for k in new):
            changed = sorted([*changed, config])
    return changed
