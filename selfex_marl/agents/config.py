"""Constants of one SelfEx lymphnode, with the paper's values as defaults (SPEC §3)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from selfex_marl.config import ConfigError, check_fields

EnvironmentTerm = Literal["distance", "similarity"]
ENVIRONMENT_TERMS: tuple[EnvironmentTerm, ...] = ("distance", "similarity")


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
    tie_tolerance: float = 1e-4
    """Two concentrations within this of the top one count as tied for α (choice)."""
    environment_term: EnvironmentTerm = "distance"
    """Third term of eq. 2(a): ``"distance"`` = K_D d / (1 + EnC), the literal reading;
    ``"similarity"`` = K_D (2 - d) / (1 + EnC) (choice)."""
    mutation: bool = True
    """False disables α and β mutations (ablations): the top antibody is always selected."""

    def __post_init__(self) -> None:
        check_fields(self, {
            "n_antibodies": ("int", 1, None),
            "antibodies_per_pattern": ("int", 1, None),
            "initial_stimulus": ("float", None, None),
            **dict.fromkeys(("k_p", "k_n", "k_env", "k_decay", "k_int", "k_ext", "tie_tolerance"), ("float", 0.0, None)),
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
        if self.environment_term not in ENVIRONMENT_TERMS:
            raise ConfigError(f"environment_term must be one of {ENVIRONMENT_TERMS}, got {self.environment_term!r}")
        if not isinstance(self.mutation, bool):
            raise ConfigError(f"mutation must be a bool, got {self.mutation!r}")
