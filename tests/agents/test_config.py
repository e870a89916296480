"""SelfExConfig: paper defaults and validation that names the field."""

from __future__ import annotations

import dataclasses

import pytest

from selfex_marl.agents import SelfExConfig


def test_paper_defaults() -> None:
    cfg = SelfExConfig()
    assert (cfg.n_antibodies, cfg.antibodies_per_pattern, cfg.initial_stimulus) == (50, 10, 0.5)
    assert (cfg.k_p, cfg.k_n, cfg.k_env, cfg.k_decay, cfg.k_int, cfg.k_ext, cfg.k_a) == (
        1.0, 0.85, 0.5, 0.25, 0.45, 0.55, 3.0,
    )
    assert (cfg.roulette_k, cfg.tie_tolerance, cfg.environment_term, cfg.mutation) == (5, 1e-4, "distance", True)
    # the most literal readings of the open points
    assert (cfg.tie_on, cfg.expected_update, cfg.energy_scaled_gain, cfg.expected_seeding) == (
        "concentration", "none", False, "perturbed",
    )


def test_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        SelfExConfig().k_p = 2.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("n_antibodies", 0),
        ("n_antibodies", 55),  # not a multiple of 10 per pattern
        ("n_antibodies", 5.0),
        ("antibodies_per_pattern", 0),
        ("initial_stimulus", float("nan")),
        ("k_p", -1.0),
        ("k_n", float("inf")),
        ("k_env", -0.1),
        ("k_decay", "0.25"),
        ("k_int", -0.45),
        ("k_ext", -0.55),
        ("k_a", 0.0),
        ("k_a", -3.0),
        ("roulette_k", 0),
        ("roulette_k", True),
        ("tie_tolerance", -1e-4),
        ("environment_term", "closeness"),
        ("mutation", 1),
        ("tie_on", "A"),
        ("expected_update", "mean"),
        ("expected_seeding", "clean"),
        ("energy_scaled_gain", 0),
    ],
)
def test_validation_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        SelfExConfig(**{field: value})


def test_valid_variants_accepted() -> None:
    cfg = SelfExConfig(n_antibodies=6, antibodies_per_pattern=2, roulette_k=None, environment_term="similarity")
    assert cfg.roulette_k is None and cfg.environment_term == "similarity"
