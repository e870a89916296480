"""Hand-computed values for every SelfEx equation (the arithmetic is in the comments)."""

from __future__ import annotations

import ast
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from selfex_marl.agents import equations as eq

S = math.sqrt(0.5)  # cos 45° = sin 45°


def test_orientation_distance_hand_values() -> None:
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    quarter_x = np.array([S, S, 0.0, 0.0])  # 90° about x: q·identity = cos 45°
    half_y = np.array([0.0, 0.0, 1.0, 0.0])  # 180° about y: q·identity = 0
    rows = np.stack([identity, -identity, quarter_x, half_y])
    # 2(1-1) = 0; |−1| = 1 -> 0 (q and −q are one rotation); 2(1 − 0.7071068) = 0.5857864; 2(1 − 0) = 2
    np.testing.assert_allclose(eq.orientation_distance(rows, identity), [0.0, 0.0, 2 - 2 * S, 2.0], atol=1e-15)
    # q = quarter_x, q' = (S, 0, S, 0): dot = S·S = 0.5 -> d = 2(1 − 0.5) = 1
    assert eq.orientation_distance(quarter_x, [S, 0.0, S, 0.0]) == pytest.approx(1.0)


def test_orientation_distance_never_negative() -> None:
    q = np.array([1.0 + 1e-15, 0.0, 0.0, 0.0])  # a rounded unit quaternion: q·q = 1 + 2e-15 > 1
    assert eq.orientation_distance(q, q) == 0.0


def test_fitness_hand_values() -> None:
    # 0.3 / (1 + 2) = 0.1; 0.5 / (1 + 0) = 0.5; 0 / (1 + 1) = 0
    np.testing.assert_allclose(eq.fitness([0.3, 0.5, 0.0], [2.0, 0.0, 1.0]), [0.1, 0.5, 0.0])


def test_affinity_counters_hand_values() -> None:
    positive = np.array([[0, 2], [1, 0]])
    pairs = np.array([[0, 4], [2, 0]])
    last = np.array([[0.0, 0.5], [0.25, 0.0]])
    # r[0,1] = 2/4 · 1.5 = 0.75; r[1,0] = 1/2 · 1.25 = 0.625; diagonal: T = 0 -> r = 0
    np.testing.assert_allclose(eq.affinity(positive, pairs, last), [[0.0, 0.75], [0.625, 0.0]])


def test_affinities_share_t_and_d_and_give_each_p_its_own_r() -> None:
    pairs = np.array([[0, 4], [2, 0]])
    last = np.array([[0.0, 0.5], [0.25, 0.0]])
    towards, from_ = eq.affinities(([[0, 2], [1, 0]], [[0, 1], [2, 0]]), pairs, last)
    # from_: r[0,1] = 1/4 · 1.5 = 0.375; r[1,0] = 2/2 · 1.25 = 1.25
    np.testing.assert_allclose(from_, [[0.0, 0.375], [1.25, 0.0]])
    assert towards.tobytes() == eq.affinity([[0, 2], [1, 0]], pairs, last).tobytes()


def test_affinity_zero_where_no_pair_event_even_with_delta() -> None:
    assert eq.affinity([[0]], [[0]], [[0.9]])[0, 0] == 0.0


@pytest.mark.parametrize(
    ("term", "expected"),
    [
        # 1·2·0.5 − 0.85·1·0.5 + 0.5·0.5/(1+1) − 0.25·0.5 = 1 − 0.425 + 0.125 − 0.125 = 0.575
        ("distance", 0.575),
        # the environment term uses 2 − d = 1.5: 0.5·1.5/2 = 0.375 -> 1 − 0.425 + 0.375 − 0.125 = 0.825
        ("similarity", 0.825),
    ],
)
def test_concentration_rate_hand_values(term: str, expected: float) -> None:
    got = eq.concentration_rate(
        [2.0], [1.0], [0.5], [0.5], [1.0], k_p=1.0, k_n=0.85, k_env=0.5, k_decay=0.25, environment_term=term
    )
    np.testing.assert_allclose(got, [expected])


def test_concentration_rate_terms_scale_with_their_constant() -> None:
    base = {"stimulation": 0.0, "suppression": 0.0, "concentration": 0.8, "distance": 0.0, "energy": 0.0}
    # only decay is left: −K_d c = −0.25 · 0.8 = −0.2
    assert eq.concentration_rate(**base, k_p=9.0, k_n=9.0, k_env=9.0, k_decay=0.25) == pytest.approx(-0.2)
    # only suppression: −K_n U c = −2 · 3 · 0.8 = −4.8
    got = eq.concentration_rate(**{**base, "suppression": 3.0}, k_p=9.0, k_n=2.0, k_env=9.0, k_decay=0.0)
    assert got == pytest.approx(-4.8)


def test_concentration_rate_rows_are_separate_evaluations_bit_for_bit() -> None:
    # C_int and C_ext as the rows of one call: each row exactly what its own call gives
    rng = np.random.default_rng(0)
    stimulation, suppression, c, d, energy = rng.random((2, 7)), rng.random((2, 7)), *rng.random((3, 7))
    constants = {"k_p": 1.3, "k_n": 0.85, "k_env": 0.5, "k_decay": 0.25, "energy_scaled_gain": True}
    both = eq.concentration_rate(stimulation, suppression, c, d, energy, **constants)
    for row in (0, 1):
        alone = eq.concentration_rate(stimulation[row], suppression[row], c, d, energy, **constants)
        assert both[row].tobytes() == alone.tobytes()


def test_combined_rate_hand_value() -> None:
    # 0.45 · 1 + 0.55 · 2 = 0.45 + 1.1 = 1.55
    assert eq.combined_rate(1.0, 2.0, 0.45, 0.55) == pytest.approx(1.55)


def test_squash_hand_values() -> None:
    # A = 0.5 -> 1/(1 + e^0) = 0.5; A = 1.5 -> 1/(1 + e^−1) = 0.7310586; A = −0.5 -> 1/(1 + e) = 0.2689414
    np.testing.assert_allclose(eq.squash([0.5, 1.5, -0.5]), [0.5, 0.7310585786300049, 0.2689414213699951])


def test_squash_extreme_stimulus_without_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow RuntimeWarning would fail here
        np.testing.assert_array_equal(eq.squash([-1e4, 1e4]), [0.0, 1.0])


@pytest.mark.parametrize(
    ("m", "n", "k_a", "expected"),
    [
        (50, 50, 3.0, 0.0),  # (50 − 50)/3 = 0
        (51, 50, 3.0, 1 / 3),  # 1/3
        (52, 50, 3.0, 2 / 3),  # 2/3
        (53, 50, 3.0, 1.0),  # 3/3 = 1
        (60, 50, 3.0, 1.0),  # 10/3 clipped to 1
        (49, 50, 3.0, 0.0),  # −1/3 clipped to 0
    ],
)
def test_beta_probability(m: int, n: int, k_a: float, expected: float) -> None:
    assert eq.beta_probability(m, n, k_a) == pytest.approx(expected)


def test_tied_at_top_within_tolerance_only() -> None:
    # 0.9 − 0.89995 = 5e-5 <= 1e-4: tied; 0.9 − 0.8998 = 2e-4 > 1e-4: not tied
    np.testing.assert_array_equal(eq.tied_at_top([0.89995, 0.9, 0.8998], 1e-4), [0, 1])
    np.testing.assert_array_equal(eq.tied_at_top([0.5, 0.9, 0.8998], 1e-4), [1])


def test_tied_at_top_tolerance_zero_is_exact_equality() -> None:
    # 0.9 and 0.9 equal; nextafter(0.9, 0) is one ulp below and no longer tied
    below = float(np.nextafter(0.9, 0.0))
    np.testing.assert_array_equal(eq.tied_at_top([0.9, below, 0.9], 0.0), [0, 2])


def test_tied_at_top_bound_is_included() -> None:
    # absolute: 1.0 − 0.25 = 0.75 exactly (binary fractions), so 0.75 is tied and 0.7499 is not
    np.testing.assert_array_equal(eq.tied_at_top([1.0, 0.75, 0.7499], 0.25), [0, 1])
    # relative: 8 − 0.25·8 = 6; negative top: −4 − 0.25·4 = −5
    np.testing.assert_array_equal(eq.tied_at_top([8.0, 6.0, 5.999], 0.25, relative=True), [0, 1])
    np.testing.assert_array_equal(eq.tied_at_top([-4.0, -5.0, -5.001], 0.25, relative=True), [0, 1])


def test_tied_at_top_relative_separates_saturated_stimuli() -> None:
    # A = 40 and 40.8: both squash to c = 1.0 exactly; 0.8/40.8 ≈ 2 % > 1e-4 relative
    a = np.array([40.0, 40.8])
    np.testing.assert_array_equal(eq.squash(a), [1.0, 1.0])
    np.testing.assert_array_equal(eq.tied_at_top(eq.squash(a), 1e-4), [0, 1])
    np.testing.assert_array_equal(eq.tied_at_top(a, 1e-4, relative=True), [1])


@pytest.mark.parametrize(
    ("rule", "expected"),
    [
        ("none", 0.25),  # kept
        ("last", 0.5),  # the last ΔS_o
        ("running_mean", 0.375),  # 0.25 seeded + 0.375 + 0.5 observed = 1.125 / 3
    ],
)
def test_update_expected_hand_values(rule: str, expected: float) -> None:
    value = eq.update_expected(0.25, 0.375, 1, rule)  # running mean: 0.25 + 0.125/2 = 0.3125
    assert eq.update_expected(value, 0.5, 2, rule) == expected


def test_energy_scaled_gain_divides_the_stimulation_term_only() -> None:
    # stimulation 1·2·0.5 = 1 becomes 1/(1 + 1) = 0.5: 0.5 − 0.425 + 0.125 − 0.125 = 0.075
    got = eq.concentration_rate([2.0], [1.0], [0.5], [0.5], [1.0], k_p=1.0, k_n=0.85, k_env=0.5, k_decay=0.25,
                                energy_scaled_gain=True)
    np.testing.assert_allclose(got, [0.075])


def test_alpha_action_paper_example() -> None:
    # paper: P (0, 0, −1) and (0, 1, 0) -> (0, 0.5, −0.5); N (1, 0, 0) and (0, 0, 0) -> (0.5, 0, 0)
    parents = [[[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]]
    np.testing.assert_array_equal(eq.alpha_action(parents), [[0.0, 0.5, -0.5], [0.5, 0.0, 0.0]])


def test_alpha_action_three_parents() -> None:
    # x: (1 + 0 + 0.5)/3 = 0.5; z: (0 − 1 + 0.25)/3 = −0.25
    parents = np.zeros((3, 2, 3))
    parents[:, 0, 0] = [1.0, 0.0, 0.5]
    parents[:, 1, 2] = [0.0, -1.0, 0.25]
    np.testing.assert_allclose(eq.alpha_action(parents), [[0.5, 0.0, 0.0], [0.0, 0.0, -0.25]])


def test_beta_action_paper_example_and_zero_phase() -> None:
    # paper: (0.8, 0.2, 0) -> (−0.8, 0, 0); a phase without force stays zero
    got = eq.beta_action([[0.8, 0.2, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(got, [[-0.8, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert not np.any(np.signbit(got[1])), "zero must stay +0.0"


@pytest.mark.parametrize(
    ("phase", "expected"),
    [
        ([0.0, 0.0, -1.0], [0.0, 0.0, 1.0]),  # negative dominant: sign flips to +
        ([0.5, -0.5, 0.0], [-0.5, 0.0, 0.0]),  # tie |x| = |y|: x, the first, wins
        ([0.0, -0.4, 0.4], [0.0, 0.4, 0.0]),  # tie |y| = |z|: y wins
        ([0.1, -0.3, 0.2], [0.0, 0.3, 0.0]),  # dominant y = −0.3 -> +0.3
    ],
)
def test_beta_action_dominant_component_and_ties(phase: list[float], expected: list[float]) -> None:
    np.testing.assert_array_equal(eq.beta_action([phase, phase]), [expected, expected])


def test_agents_package_never_imports_mujoco() -> None:
    package = Path(eq.__file__).parent
    for path in package.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n.split(".")[0] == "mujoco" for n in names), f"{path.name} imports mujoco"


# ----- cases mutation testing found missing (docs/reliability.md) ------------------------------------


def test_beta_action_keeps_each_phase_apart() -> None:
    # two different phases: P's dominant is x (0.8), N's is z (|−0.5|); each flipped, the rest zeroed
    np.testing.assert_array_equal(eq.beta_action([[0.8, 0.2, 0.1], [0.3, 0.1, -0.5]]),
                                  [[-0.8, 0.0, 0.0], [0.0, 0.0, 0.5]])


def test_tied_at_top_includes_the_exact_bound() -> None:
    np.testing.assert_array_equal(eq.tied_at_top([0.9, 0.9, 0.5], 0.0), [0, 1])  # tolerance 0: exact ties only
    np.testing.assert_array_equal(eq.tied_at_top([1.0, 0.75, 0.5], 0.25), [0, 1])  # 1 − 0.25 = 0.75 exactly


def test_combined_rate_multiplies_each_rate_by_its_constant() -> None:
    # 0.5 · 2 + 0.25 · 4 = 2 (a divide would give 0.25 + 0.0625)
    assert eq.combined_rate(2.0, 4.0, 0.5, 0.25) == 2.0


def test_affinity_of_a_single_pair_event() -> None:
    # T = 1, P = 1, D = 0.5: r = 1/1 · 1.5 (max(T, 1) must not raise T = 1 to anything)
    assert eq.affinity([[1]], [[1]], [[0.5]])[0, 0] == 1.5


def test_beta_action_takes_any_leading_shape() -> None:
    # (..., 3): one phase alone, and a stack of (2, 3) actions, flip along the last axis only
    np.testing.assert_array_equal(eq.beta_action([0.1, -0.7, 0.2]), [0.0, 0.7, 0.0])
    stack = eq.beta_action([[[0.8, 0.2, 0.1], [0.3, 0.1, -0.5]], [[0.0, 0.0, 0.0], [0.0, 0.9, 0.1]]])
    np.testing.assert_array_equal(stack, [[[-0.8, 0.0, 0.0], [0.0, 0.0, 0.5]], [[0.0, 0.0, 0.0], [0.0, -0.9, 0.0]]])


def test_tied_at_top_is_absolute_unless_asked_relative() -> None:
    # top 2, tolerance 0.5: absolute bound 1.5 leaves 1.2 out; relative bound 2 − 0.5·2 = 1 takes it in
    np.testing.assert_array_equal(eq.tied_at_top([2.0, 1.2], 0.5), [0])
    np.testing.assert_array_equal(eq.tied_at_top([2.0, 1.2], 0.5, relative=True), [0, 1])
