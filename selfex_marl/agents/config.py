"""Constants of one SelfEx lymphnode, with the paper's values as defaults (``docs/selfex.md``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Literal

from selfex_marl.config import ConfigError, check_fields

EnvironmentTerm = Literal["distance", "similarity"]
ENVIRONMENT_TERMS: tuple[EnvironmentTerm, ...] = ("distance", "similarity")
TieOn = Literal["concentration", "stimulus", "exact"]
TIE_ON: tuple[TieOn, ...] = ("concentration", "stimulus", "exact")
ExpectedUpdate = Literal["none", "running_mean", "last"]
EXPECTED_UPDATES: tuple[ExpectedUpdate, ...] = ("none", "running_mean", "last")
ExpectedSeeding = Literal["perturbed", "unperturbed", "pattern_mean"]
EXPECTED_SEEDINGS: tuple[ExpectedSeeding, ...] = ("perturbed", "unperturbed", "pattern_mean")
CHOICES: dict[str, tuple[str, ...]] = {
    "environment_term": ENVIRONMENT_TERMS, "tie_on": TIE_ON, "expected_update": EXPECTED_UPDATES,
    "expected_seeding": EXPECTED_SEEDINGS,
}
"""The fields that take one of a few words, and their words."""


@dataclass(frozen=True, slots=True)
class SelfExConfig:
    """Constants of the immune network of one unit.

    Raises:
        ConfigError: from ``__post_init__``, naming the field, when a value is out of range
            (a ``ValueError``; the one validator is :func:`selfex_marl.config.check_fields`).
    """

    n_antibodies: int = 50
    """Antibodies per lymphnode after seeding (the initial N of eq. 3); paper: 50."""
    antibodies_per_pattern: int = 10
    """Seeded antibodies per movement pattern, spread over orientations (choice: 10 x 5 patterns)."""
    initial_stimulus: float = 0.5
    """Initial raw stimulus A of every antibody; c_init = squash(A) = 0.5 for A = 0.5."""
    k_p: float = 1.0
    """K_p of eq. 2(a): weight of stimulation."""
    k_n: float = 0.85
    """K_n of eq. 2(a): weight of suppression."""
    k_env: float = 0.5
    """K_D of eq. 2(a): weight of the environment (orientation) term."""
    k_decay: float = 0.25
    """K_d of eq. 2(a): decay rate."""
    k_int: float = 0.45
    """K_int of eq. 2(c): weight of the internal network."""
    k_ext: float = 0.55
    """K_ext of eq. 2(c): weight of the external network."""
    k_a: float = 3.0
    """K_a of eq. 3: the larger, the rarer β mutations."""
    roulette_k: int | None = 5
    """First selection: roulette over the k nearest antibodies by eq. 1(a) (choice: 5);
    None = over all antibodies, the literal reading."""
    tie_on: TieOn = "concentration"
    """What α's "same concentration level" compares: ``"concentration"`` = c within
    ``tie_tolerance`` (absolute) of the top c, the paper's noun; ``"stimulus"`` = A before
    squashing within ``tie_tolerance`` x |A_top| of the top A (relative); ``"exact"`` = c
    equal to the top c in float64, what the paper's Java doubles would see."""
    tie_tolerance: float = 1e-4
    """Tolerance of the α tie: absolute on c, relative on A; unused by ``"exact"`` (choice)."""
    environment_term: EnvironmentTerm = "distance"
    """Third term of eq. 2(a): ``"distance"`` = K_D d / (1 + EnC), the literal reading;
    ``"similarity"`` = K_D (2 - d) / (1 + EnC) (choice)."""
    mutation: bool = True
    """False disables α and β mutations (ablations): the top antibody is always selected."""
    expected_update: ExpectedUpdate = "none"
    """ΔS_exp of the selected antibody after each evaluation: ``"none"`` keeps the seeded
    value (the paper never updates it, the literal reading); ``"running_mean"`` averages
    every ΔS_o observed, the seeded value counting as one; ``"last"`` = the last ΔS_o."""
    energy_scaled_gain: bool = False
    """True divides eq. 2(a)'s stimulation term by (1 + EnC_i), the Discussion's "the
    increase of the antibody concentration will not be substantial if the consumed energy
    is high"; False is eq. 2(a) as printed."""
    expected_seeding: ExpectedSeeding = "perturbed"
    """Where a seeded antibody's ΔS_exp comes from: ``"perturbed"`` = its own perturbed
    pre-experiment interval (literal); ``"unperturbed"`` = the unit's mean ΔS under its
    pattern without perturbations; ``"pattern_mean"`` = the unit's mean ΔS over all the
    pattern's perturbed intervals."""

    def __post_init__(self) -> None:
        check_fields(self, {
            "n_antibodies": ("int", 1, None),
            "antibodies_per_pattern": ("int", 1, None),
            "initial_stimulus": ("float", None, None),
            **dict.fromkeys(("k_p", "k_n", "k_env", "k_decay", "k_int", "k_ext", "tie_tolerance"),
                            ("float", 0.0, None)),
            "k_a": ("float", 0.0, None),
            **({} if self.roulette_k is None else {"roulette_k": ("int", 1, None)}),
        })
        if self.n_antibodies % self.antibodies_per_pattern:
            raise ConfigError(
                f"n_antibodies ({self.n_antibodies}) must be a multiple of "
                f"antibodies_per_pattern ({self.antibodies_per_pattern})"
            )
        if self.k_a == 0.0:
            raise ConfigError("k_a=0.0 is invalid: must be > 0")
        for name, choices in CHOICES.items():
            if getattr(self, name) not in choices:
                raise ConfigError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")
        for name in ("mutation", "energy_scaled_gain"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be a bool, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SelfExConfig:
        """The config of ``values``, some or all of its fields: ``--selfex`` overrides, a
        ``best.json``'s ``"selfex"``, a controller's ``options["selfex"]``; the rest default.

        ``None`` for a field whose words include ``"none"`` (``expected_update``) is that
        word, as ``--selfex expected_update=none`` reads it.

        Raises:
            ConfigError: ``values`` is not a mapping, names an unknown field, or a value is invalid.
        """
        if not isinstance(values, Mapping):
            raise ConfigError(f"a SelfEx config must be a mapping of its fields, got {type(values).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(map(str, values)) - set(known))
        if unknown:
            raise ConfigError(f"unknown SelfEx config field(s) {unknown}; known: {sorted(known)}")
        return cls(**{name: "none" if value is None and "none" in CHOICES.get(name, ()) else value
                      for name, value in values.items()})
