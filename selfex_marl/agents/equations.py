"""The equations of SelfEx (paper eq. 1-3), one small pure function each.

Every function works on numpy arrays element-wise (or row-wise where it says so) and
holds no state. Symbols: q a quaternion (w, x, y, z), ΔS a distance travelled in one
interval (``expected_distance``), EnC a unit's energy in one interval (``energy``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfex_marl.agents.config import EnvironmentTerm, ExpectedUpdate


def orientation_distance(q: ArrayLike, q_prime: ArrayLike) -> NDArray[np.float64]:
    """Eq. 1(a): d(q, q') = 2 (1 - |q · q'|), in [0, 2].

    Args:
        q: one quaternion (4,) or one per row (M, 4).
        q_prime: the unit's current orientation (4,).

    Returns:
        d per row of ``q`` (a 0-d array for a single quaternion). ``q`` and ``-q`` are
        the same rotation and give d = 0.
    """
    dot = np.abs(np.asarray(q, dtype=np.float64) @ np.asarray(q_prime, dtype=np.float64))
    # rounding can push |q·q'| of unit quaternions a hair above 1
    return 2.0 * (1.0 - np.minimum(dot, 1.0))


def fitness(expected_distance: ArrayLike, energy: ArrayLike) -> NDArray[np.float64]:
    """Eq. 1(b): f = ΔS / (1 + EnC), the roulette weight of the first selection."""
    return np.asarray(expected_distance, dtype=np.float64) / (1.0 + np.asarray(energy, dtype=np.float64))


def affinity(positive_count: ArrayLike, pair_count: ArrayLike, last_delta: ArrayLike) -> NDArray[np.float64]:
    """Eq. 2(b) as counters (``docs/selfex.md``): r = P / T · (1 + D), and r = 0 where T = 0.

    Args:
        positive_count: P[i→j], how often i raised its affinity towards j.
        pair_count: T[i, j], how many pair events {i, j} happened.
        last_delta: D[i, j], δ = |ΔS_o − ΔS_exp| of the last pair event.

    Returns:
        r[i, j], i's affinity towards j, in [0, 1 + D].

    P counts a subset of the pair events, so P <= T, and P = 0 where T = 0: dividing by
    max(T, 1) gives exactly P / T where T > 0 and 0 elsewhere, without a masked divide.
    """
    return affinities((positive_count,), pair_count, last_delta)[0]


def affinities(
    positive_counts: Sequence[ArrayLike], pair_count: ArrayLike, last_delta: ArrayLike,
) -> list[NDArray[np.float64]]:
    """Eq. 2(b) (:func:`affinity`) for several P over the same T and D, e.g. both directions of an edge.

    max(T, 1) and 1 + D are computed once; each r is the same as :func:`affinity` gives.
    """
    divisor = np.maximum(np.asarray(pair_count), 1)
    gain = 1.0 + np.asarray(last_delta, dtype=np.float64)
    rates = [np.asarray(p) / divisor for p in positive_counts]
    for r in rates:
        r *= gain  # in place: the same products, one array less to fill
    return rates


def concentration_rate(
    stimulation: ArrayLike,
    suppression: ArrayLike,
    concentration: ArrayLike,
    distance: ArrayLike,
    energy: ArrayLike,
    *,
    k_p: float,
    k_n: float,
    k_env: float,
    k_decay: float,
    environment_term: EnvironmentTerm = "distance",
    energy_scaled_gain: bool = False,
) -> NDArray[np.float64]:
    """Eq. 2(a): C_i = K_p c_i Σ_j r_ji c_j − K_n c_i Σ_k r_ik c_k + K_D e_i / (1 + EnC_i) − K_d c_i.

    Evaluated over the own node's antibodies (C_int) and over the neighbours' (C_ext); the
    caller supplies the sums, for both at once as the rows of (2, M) arrays (the other
    arguments broadcast).

    Args:
        stimulation: Σ_j r[j→i] c_j for each antibody i.
        suppression: Σ_k r[i→k] c_k for each antibody i.
        concentration: c_i.
        distance: d(q_i, q') of eq. 1(a) to the unit's current orientation.
        energy: EnC_i.
        k_p: K_p, stimulation weight.
        k_n: K_n, suppression weight.
        k_env: K_D, environment weight.
        k_decay: K_d, decay rate.
        environment_term: ``"distance"``: e = d (literal); ``"similarity"``: e = 2 − d.
        energy_scaled_gain: divide the stimulation term by (1 + EnC_i) (the Discussion's
            prose); False is the equation as printed.

    Returns:
        C_i for each antibody.
    """
    c = np.asarray(concentration, dtype=np.float64)
    d = np.asarray(distance, dtype=np.float64)
    environment = d if environment_term == "distance" else 2.0 - d
    gain = k_p * np.asarray(stimulation, dtype=np.float64) * c
    if energy_scaled_gain:
        gain = gain / (1.0 + np.asarray(energy, dtype=np.float64))
    return (
        gain
        - k_n * np.asarray(suppression, dtype=np.float64) * c
        + k_env * environment / (1.0 + np.asarray(energy, dtype=np.float64))
        - k_decay * c
    )


def combined_rate(c_int: ArrayLike, c_ext: ArrayLike, k_int: float, k_ext: float) -> NDArray[np.float64]:
    """Eq. 2(c): ΔA / Δt = K_int C_int + K_ext C_ext (Δt = one interval)."""
    return k_int * np.asarray(c_int, dtype=np.float64) + k_ext * np.asarray(c_ext, dtype=np.float64)


def squash(stimulus: ArrayLike) -> NDArray[np.float64]:
    """Ishiguro's squashing: c = 1 / (1 + exp(0.5 − A)), so A = 0.5 gives c = 0.5."""
    with np.errstate(over="ignore"):  # exp overflow for A << 0 correctly gives c = 0
        return 1.0 / (1.0 + np.exp(0.5 - np.asarray(stimulus, dtype=np.float64)))


def beta_probability(m: int, n: int, k_a: float) -> float:
    """Eq. 3: P_β = (M − N) / K_a, clipped to [0, 1].

    Args:
        m: M, the current number of antibodies.
        n: N, the number at the start or at the last β mutation.
        k_a: K_a > 0.
    """
    return min(1.0, max(0.0, (m - n) / k_a))


def tied_at_top(values: ArrayLike, tolerance: float, relative: bool = False) -> NDArray[np.intp]:
    """Ids of the antibodies whose value is within ``tolerance`` of the highest, bound included.

    The α condition holds when this returns two or more ids.

    Args:
        values: c (or A, before squashing) per antibody.
        tolerance: >= 0; 0 means exactly equal in float64.
        relative: the bound is ``top − tolerance · |top|`` instead of ``top − tolerance``.
    """
    v = np.asarray(values, dtype=np.float64)
    top = float(v.max())  # the bound in Python floats: the same double, without numpy scalar arithmetic
    return np.nonzero(v >= top - tolerance * (abs(top) if relative else 1.0))[0]


def update_expected(expected: float, observed: float, count: int, rule: ExpectedUpdate) -> float:
    """ΔS_exp of the selected antibody after observing ΔS_o (the paper is silent; a choice).

    Args:
        expected: ΔS_exp before this interval.
        observed: ΔS_o of this interval.
        count: how many values ``expected`` already averages (1 for a seeded antibody).
        rule: ``"none"`` keeps ``expected``; ``"last"`` returns ``observed``;
            ``"running_mean"`` returns the mean over ``count + 1`` values.
    """
    if rule == "none":
        return expected
    if rule == "last":
        return observed
    return expected + (observed - expected) / (count + 1)


def alpha_action(actions: ArrayLike) -> NDArray[np.float64]:
    """α mutation: the component-wise mean of the tied antibodies' actions.

    Args:
        actions: (K, 2, 3) forces per phase of the K tied antibodies.

    Returns:
        (2, 3); the paper's example P (0, 0, −1) and (0, 1, 0) gives (0, 0.5, −0.5).
    """
    return np.mean(np.asarray(actions, dtype=np.float64), axis=0)


def beta_action(action: ArrayLike) -> NDArray[np.float64]:
    """β mutation: per phase keep only the dominant component, with its sign flipped.

    Args:
        action: (..., 3) forces, e.g. (2, 3) for phases P and N.

    Returns:
        Same shape: (0.8, 0.2, 0) -> (−0.8, 0, 0); a zero phase stays zero; on a tie of
        |components| the first of x, y, z wins.
    """
    a = np.asarray(action, dtype=np.float64)
    dominant = np.argmax(np.abs(a), axis=-1)[..., np.newaxis]  # argmax: first on ties
    out = np.zeros_like(a)
    # 0.0 - x instead of -x: a zero component stays +0.0
    np.put_along_axis(out, dominant, 0.0 - np.take_along_axis(a, dominant, axis=-1), axis=-1)
    return out
