"""Lymphnode: selection, affinities (eq. 2(b)), the two-round protocol, eq. 2 update, α / β.

Chains are driven by scripted observations (ΔS_o and orientations drawn once from a
seeded rng), and every message makes a round trip through bytes on its way.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from selfex_marl.agents import (
    ORIGIN_ALPHA,
    ORIGIN_BETA,
    Lymphnode,
    Repertoire,
    SelfExConfig,
)
from selfex_marl.agents import equations as eq
from selfex_marl.agents.link import IntervalReport
from selfex_marl.messaging.bus import ChainTopology, TopologyError
from selfex_marl.messaging.messages import (
    Message,
    MessageError,
    Stimulation,
    Suppression,
    message_from_bytes,
)

S = math.sqrt(0.5)
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
QUARTER_X = np.array([S, S, 0.0, 0.0])  # d(IDENTITY, QUARTER_X) = 2 − √2
HALF_Y = np.array([0.0, 0.0, 1.0, 0.0])  # d(IDENTITY, HALF_Y) = 2
ALONE = ChainTopology(["unit_0"])  # a chain of one: no neighbours


# ----- building and driving chains ---------------------------------------------------------


def unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def random_repertoire(rng: np.random.Generator, m: int) -> Repertoire:
    raw = rng.normal(size=(m, 2, 3)) * (rng.random((m, 2, 3)) < 0.6)
    l1 = np.abs(raw).sum(axis=2, keepdims=True)
    actions = raw / np.maximum(l1, 1e-12) * rng.random((m, 2, 1))  # |m|_1 < 1 per phase
    return Repertoire(
        conditions=unit_quaternions(rng, m),
        actions=actions,
        expected_distance=rng.uniform(0.05, 0.5, m),
        energy=np.abs(actions).sum(axis=(1, 2)),
        origin=np.arange(m) % 5,
    )


def make_chain(n: int, m: int, seed: int, configs: SelfExConfig | Sequence[SelfExConfig]) -> list[Lymphnode]:
    if isinstance(configs, SelfExConfig):
        configs = [configs] * n
    ids = [f"unit_{k}" for k in range(n)]
    return [
        Lymphnode(
            ids[k],
            random_repertoire(np.random.default_rng([seed, k, 0]), m),
            ChainTopology(ids),
            configs[k],
            np.random.default_rng([seed, k, 1]),
        )
        for k in range(n)
    ]


@dataclass(frozen=True)
class Script:
    """Scripted observations: the start orientation, then per interval ΔS_o and q' per node."""

    start: np.ndarray  # (n, 4)
    observed: np.ndarray  # (T, n)
    orientation: np.ndarray  # (T, n, 4)

    @classmethod
    def random(cls, n: int, intervals: int, seed: int) -> Script:
        rng = np.random.default_rng(seed)
        return cls(
            unit_quaternions(rng, n),
            rng.uniform(0.0, 0.6, (intervals, n)),
            unit_quaternions(rng, intervals * n).reshape(intervals, n, 4),
        )


def by_bytes(messages: list[Message]) -> list[Message]:
    return [message_from_bytes(m.to_bytes()) for m in messages]


def start(nodes: list[Lymphnode], script: Script) -> None:
    for k, node in enumerate(nodes):
        node.select_initial(script.start[k])


def step(
    nodes: list[Lymphnode],
    t: int,
    script: Script,
    shuffle: np.random.Generator | None = None,
    after_signals: Callable[[list[Lymphnode]], None] | None = None,
) -> list[IntervalReport]:
    """One interval for every node, each phase for all nodes before the next.

    With ``shuffle``, each phase visits the nodes in a random order and messages arrive
    in a random order.
    """
    n = len(nodes)

    def order() -> list[int]:
        return list(shuffle.permutation(n)) if shuffle is not None else list(range(n))

    def deliver(messages: list[Message], k: int) -> list[Message]:
        mine = [m for m in by_bytes(messages) if m.receiver == nodes[k].agent_id]
        return [mine[i] for i in shuffle.permutation(len(mine))] if shuffle is not None else mine

    for k in order():
        for phase in (0, 1):
            nodes[k].action(phase)
        nodes[k].evaluate(script.observed[t, k])
    signals = [m for k in order() for m in nodes[k].signals(t)]
    for k in order():
        nodes[k].receive_signals(deliver(signals, k))
    if after_signals is not None:
        after_signals(nodes)
    amounts = [m for k in order() for m in nodes[k].amounts(t)]
    reports: dict[int, IntervalReport] = {}
    for k in order():
        nodes[k].receive_amounts(deliver(amounts, k))
        reports[k] = nodes[k].adapt(script.orientation[t, k])
    return [reports[k] for k in range(n)]


def assert_mirrored(nodes: list[Lymphnode]) -> None:
    """Both ends of each shared external network give the same cross affinities, both ways."""
    for a, b in zip(nodes, nodes[1:]):
        np.testing.assert_array_equal(a.affinities_towards(b.agent_id), b.affinities_from(a.agent_id))
        np.testing.assert_array_equal(a.affinities_from(b.agent_id), b.affinities_towards(a.agent_id))


def fixed_repertoire(
    conditions: Sequence, expected: Sequence[float], energy: Sequence[float], actions: np.ndarray | None = None
) -> Repertoire:
    m = len(expected)
    return Repertoire(
        conditions=np.asarray(conditions, dtype=float),
        actions=np.zeros((m, 2, 3)) if actions is None else actions,
        expected_distance=expected,
        energy=energy,
        origin=np.arange(m) % 5,
    )


# ----- eq. 1: first selection, feedback ----------------------------------------------------


def roulette_node(seed: int, roulette_k: int | None, expected: Sequence[float]) -> Lymphnode:
    # distances to IDENTITY: 0, 0, then 2 − √2 and 2 for the rest
    conditions = [IDENTITY, IDENTITY, QUARTER_X, QUARTER_X, HALF_Y, HALF_Y]
    rep = fixed_repertoire(conditions, expected, [0.0, 1.0, 0.0, 1.0, 2.0, 0.0])
    cfg = SelfExConfig(n_antibodies=6, antibodies_per_pattern=1, roulette_k=roulette_k)
    return Lymphnode("unit_0", rep, ALONE, cfg, np.random.default_rng(seed))


def test_roulette_only_among_the_k_nearest_and_never_zero_fitness() -> None:
    # k = 2: candidates 0 and 1; f_1 = 0 / (1 + 1) = 0, so 0 always wins, even though 2..5 are fitter
    picks = {roulette_node(s, 2, [0.1, 0.0, 0.9, 0.9, 0.9, 0.9]).select_initial(IDENTITY) for s in range(200)}
    assert picks == {0}


def test_roulette_uniform_when_all_fitness_zero() -> None:
    picks = [roulette_node(s, 2, [0.0, 0.0, 0.9, 0.9, 0.9, 0.9]).select_initial(IDENTITY) for s in range(400)]
    assert set(picks) == {0, 1} and 150 < picks.count(0) < 250


def test_roulette_over_all_is_fitness_proportionate() -> None:
    expected = [0.1, 0.2, 0.3, 0.2, 0.3, 0.0]
    f = np.array(expected) / (1.0 + np.array([0.0, 1.0, 0.0, 1.0, 2.0, 0.0]))  # eq. 1(b): 0.1, 0.1, 0.3, 0.1, 0.1, 0
    picks = [roulette_node(s, None, expected).select_initial(IDENTITY) for s in range(2000)]
    freq = np.bincount(picks, minlength=6) / len(picks)
    np.testing.assert_allclose(freq, f / f.sum(), atol=0.035)  # 1/7, 1/7, 3/7, 1/7, 1/7, 0


def test_action_is_a_copy_of_the_selected_phase() -> None:
    actions = np.zeros((3, 2, 3))
    actions[1] = [[0.0, 0.5, -0.5], [1.0, 0.0, 0.0]]
    rep = fixed_repertoire([IDENTITY, QUARTER_X, HALF_Y], [0.1, 0.1, 0.1], [0.0, 0.0, 0.0], actions)
    cfg = SelfExConfig(n_antibodies=3, antibodies_per_pattern=1, roulette_k=1)
    node = Lymphnode("unit_0", rep, ALONE, cfg, np.random.default_rng(0))
    assert node.select_initial(QUARTER_X) == 1  # the only candidate with k = 1 is the nearest
    p = node.action(0)
    np.testing.assert_array_equal(p, [0.0, 0.5, -0.5])
    np.testing.assert_array_equal(node.action(1), [1.0, 0.0, 0.0])
    p[0] = 9.0
    np.testing.assert_array_equal(node.action(0), [0.0, 0.5, -0.5])
    with pytest.raises(ValueError, match="phase"):
        node.action(2)


@pytest.mark.parametrize(
    ("observed", "sign", "delta"),
    [(0.375, 1, 0.125), (0.25, 1, 0.0), (0.0, -1, 0.25)],  # ΔS_exp = 0.25; ΔS_o = ΔS_exp counts as positive
)
def test_feedback(observed: float, sign: int, delta: float) -> None:
    rep = fixed_repertoire([IDENTITY, HALF_Y], [0.25, 0.5], [0.0, 0.0])
    cfg = SelfExConfig(n_antibodies=2, antibodies_per_pattern=1, roulette_k=1)
    node = Lymphnode("unit_0", rep, ALONE, cfg, np.random.default_rng(0))
    node.select_initial(IDENTITY)
    fb = node.evaluate(observed)
    assert (fb.sign, fb.delta) == (sign, delta) and node.feedback == fb


# ----- eq. 2(b): affinities -----------------------------------------------------------------------


def hand_chain() -> list[Lymphnode]:
    """3 nodes x 3 antibodies; selected A:0, B:1, C:2 via roulette_k = 1 at that condition."""
    cfg = SelfExConfig(n_antibodies=3, antibodies_per_pattern=1, roulette_k=1, mutation=False)
    conditions = [IDENTITY, QUARTER_X, HALF_Y]
    expected = [[0.25, 0.1, 0.1], [0.1, 0.5, 0.1], [0.1, 0.1, 0.125]]
    ids = ["unit_0", "unit_1", "unit_2"]
    nodes = [
        Lymphnode(ids[k], fixed_repertoire(conditions, expected[k], [0.0, 1.0, 2.0]),
                  ChainTopology(ids), cfg, np.random.default_rng(k))
        for k in range(3)
    ]
    for k, node in enumerate(nodes):
        assert node.select_initial(conditions[k]) == k
    return nodes


def test_signals_carry_feedback_of_the_selected() -> None:
    a, b, c = hand_chain()
    for node, observed in zip((a, b, c), (0.375, 0.25, 0.625)):
        node.evaluate(observed)
    (to_b,) = a.signals(0)
    assert to_b == Stimulation("unit_0", "unit_1", 0, "signal", antibody=0, delta=0.125, antibody_count=3)
    to_a, to_c = b.signals(0)
    assert to_a == Suppression("unit_1", "unit_0", 0, "signal", antibody=1, delta=0.25, antibody_count=3)
    assert to_c.receiver == "unit_2" and isinstance(to_c, Suppression)


def signalled_hand_chain() -> list[Lymphnode]:
    """:func:`hand_chain` after interval 0's signals.

    A: ΔS_o 0.375 vs 0.25 -> s = +1, δ = 0.125; B: 0.25 vs 0.5 -> −1, 0.25; C: 0.625 vs 0.125 -> +1, 0.5.
    """
    a, b, c = hand_chain()
    for node, observed in zip((a, b, c), (0.375, 0.25, 0.625)):
        node.evaluate(observed)
    signals = by_bytes(a.signals(0) + b.signals(0) + c.signals(0))
    for node in (a, b, c):
        node.receive_signals([m for m in signals if m.receiver == node.agent_id])
    return [a, b, c]


def test_affinities_after_one_interval_by_hand() -> None:
    a, b, c = signalled_hand_chain()

    # one pair event per pair (T = 1): r = 1 · (1 + δ) in the raised direction, 0 in the other
    # internal A: x = 0 with 1 and 2; s = +1 -> 1 and 2 raise towards 0
    np.testing.assert_array_equal(a.affinities(), [[0, 0, 0], [1.125, 0, 0], [1.125, 0, 0]])
    # internal B: x = 1, s = −1 -> 1 raises towards 0 and 2
    np.testing.assert_array_equal(b.affinities(), [[0, 0, 0], [1.25, 0, 1.25], [0, 0, 0]])
    # internal C: x = 2, s = +1 -> 0 and 1 raise towards 2
    np.testing.assert_array_equal(c.affinities(), [[0, 0, 1.5], [0, 0, 1.5], [0, 0, 0]])

    # A–B. A's event: A0 (+1) with B's unselected 0, 2 -> B0, B2 raise towards A0 (δ 0.125).
    # B's event: B1 (−1) with A's unselected 1, 2 -> B1 raises towards A1, A2 (δ 0.25). Nothing A -> B.
    np.testing.assert_array_equal(a.affinities_towards("unit_1"), np.zeros((3, 3)))
    np.testing.assert_array_equal(a.affinities_from("unit_1"), [[1.125, 0, 0], [0, 1.25, 1.25], [1.125, 0, 0]])
    # B–C. B's event: B1 (−1) with C0, C1 -> B1 raises towards them (δ 0.25).
    # C's event: C2 (+1) with B's unselected 0, 2 -> B0, B2 raise towards C2 (δ 0.5). Nothing C -> B.
    np.testing.assert_array_equal(b.affinities_towards("unit_2"), [[0, 0, 1.5], [1.25, 1.25, 0], [0, 0, 1.5]])
    np.testing.assert_array_equal(b.affinities_from("unit_2"), np.zeros((3, 3)))
    assert_mirrored([a, b, c])
    with pytest.raises(ValueError, match="'unit_2' is not a neighbour"):
        a.affinities_towards("unit_2")
    with pytest.raises(ValueError, match="'unit_2' is not a neighbour"):
        a.affinities_from("unit_2")


def test_affinities_after_a_positive_and_a_negative_event_by_hand() -> None:
    """Cells with two pair events: T divides, the last δ counts, each sign raises its own direction."""
    ids = ["unit_0", "unit_1"]
    a, b = (  # every antibody at IDENTITY with ΔS_exp 0.25: roulette_k = 1 picks antibody 0
        Lymphnode(ids[k], fixed_repertoire([IDENTITY] * m, [0.25] * m, [1.0] * m), ChainTopology(ids),
                  SelfExConfig(n_antibodies=m, antibodies_per_pattern=1, roulette_k=1, mutation=False),
                  np.random.default_rng(k))
        for k, m in enumerate((2, 3))
    )
    # interval 0: A0 +1 (δ 0.125), B0 −1 (δ 0.25); interval 1: A0 −1 (δ 0.25), B1 +1 (δ 0.5)
    script = Script(np.array([IDENTITY, IDENTITY]), np.array([[0.375, 0.0], [0.0, 0.75]]), np.full((2, 2, 4), IDENTITY))
    start([a, b], script)
    step([a, b], 0, script)
    # A0 is stimulated by A1 and by B1, B2 (they raised towards it), A1 suppressed; B0 raised towards
    # everything but A0, so is suppressed, and B1, B2 tie above it: the first, B1, is selected
    assert (a.selected, b.selected) == (0, 1)
    step([a, b], 1, script)

    # internal A: {0, 1} twice: +1 raised 1 -> 0, −1 raised 0 -> 1; T = 2, D = 0.25 (the last δ)
    np.testing.assert_array_equal(a.affinities(), [[0, 0.625], [0.625, 0]])
    # internal B: {0, 1}: −1 raised 0 -> 1, then B1's +1 raised 0 -> 1 again: 2/2 · 1.5; {0, 2}: once, −1 (δ 0.25);
    # {1, 2}: once, +1 raised 2 -> 1 (δ 0.5)
    np.testing.assert_array_equal(b.affinities(), [[0, 1.5, 1.25], [0, 0, 0], [0, 1.5, 0]])
    # cross, interval 0: A0 (+1) with B1, B2 -> they raise towards A0 (δ 0.125); B0 (−1) with A1 -> B0 -> A1 (0.25).
    # interval 1: A0 (−1) with B0, B2 -> A0 raises towards them (δ 0.25); B1 (+1) with A1 -> A1 -> B1 (0.5).
    # {A0, B2} twice: 1/2 · 1.25 both ways
    np.testing.assert_array_equal(a.affinities_towards("unit_1"), [[1.25, 0, 0.625], [0, 1.5, 0]])
    np.testing.assert_array_equal(a.affinities_from("unit_1"), [[0, 1.25], [1.125, 0], [0.625, 0]])
    assert_mirrored([a, b])


def test_affinity_readings_are_new_arrays() -> None:
    _, b, _ = signalled_hand_chain()
    for read in (b.affinities, lambda: b.affinities_towards("unit_2"), lambda: b.affinities_from("unit_0")):
        first = read()
        kept = first.copy()
        first[...] = 7.0
        np.testing.assert_array_equal(read(), kept)
    amounts = b.amounts(0)  # and the node's own sums are untouched
    np.testing.assert_array_equal(amounts[2].amounts, np.full(3, 0.5) @ b.affinities_towards("unit_2"))


@pytest.mark.parametrize(("mutation", "seed", "intervals"), [(False, 11, 8), (True, 13, 16)])
def test_affinities_match_a_reference_over_a_scripted_run(mutation: bool, seed: int, intervals: int) -> None:
    """A plain-Python reading of the pair events, β resets and eq. 2(b) (docs/selfex.md), every interval."""
    n, m = 3, 5
    configs = [SelfExConfig(n_antibodies=m, antibodies_per_pattern=1, mutation=mutation, tie_tolerance=tol, k_a=2.0)
               for tol in (0.02, 0.0, 0.02)]  # with mutation: α now and then in units 0 and 2, β after some
    nodes = make_chain(n, m, seed=seed, configs=configs)
    script = Script.random(n, intervals, seed=seed + 1)
    pair_count: dict[frozenset, int] = defaultdict(int)
    last_delta: dict[frozenset, float] = {}
    positive: dict[tuple, int] = defaultdict(int)  # (raiser, target) of (node, antibody)
    forgotten: set[frozenset] = set()  # pairs a β reset, not formed again since
    fractions = renewed = False  # seen a pair with 0 < P[x→y] < T (T matters); one formed again after a β

    def event(x: tuple, y: tuple, sign: int, delta: float) -> None:
        nonlocal renewed
        renewed = renewed or frozenset((x, y)) in forgotten
        forgotten.discard(frozenset((x, y)))
        pair_count[frozenset((x, y))] += 1
        last_delta[frozenset((x, y))] = delta
        positive[(y, x) if sign > 0 else (x, y)] += 1

    def reset(a: int) -> None:  # β in node a: every pair with one of its antibodies forgotten, on both sides
        forgotten.update(key for key in pair_count if any(node == a for node, _ in key))
        for table in (pair_count, last_delta, positive):
            for key in [key for key in table if any(node == a for node, _ in key)]:
                del table[key]

    def affinity(x: tuple, y: tuple) -> float:  # r[x→y] = P[x→y] / T · (1 + D), 0 while T = 0
        count = pair_count[frozenset((x, y))]
        return positive[(x, y)] / count * (1 + last_delta[frozenset((x, y))]) if count else 0.0

    def reference(a: int, b: int) -> np.ndarray:  # r[(a, i)→(b, j)] indexed [i, j]
        size = [node.antibody_count for node in nodes]
        return np.array([[affinity((a, i), (b, j)) for j in range(size[b])] for i in range(size[a])])

    def check(nodes: list[Lymphnode]) -> None:  # after the signals: both copies of a cross table up to date
        for a, node in enumerate(nodes):
            np.testing.assert_array_equal(node.affinities(), reference(a, a))
            for b in (a - 1, a + 1):
                if 0 <= b < n:
                    np.testing.assert_array_equal(node.affinities_towards(f"unit_{b}"), reference(a, b))
                    np.testing.assert_array_equal(node.affinities_from(f"unit_{b}"), reference(b, a))

    start(nodes, script)
    signs = set()
    betas = 0
    for t in range(intervals):
        sel = [node.selected for node in nodes]
        size = [node.antibody_count for node in nodes]
        for a in range(n):  # interval t's pair events, internal and with both neighbours
            expected = nodes[a].repertoire.expected_distance[sel[a]]
            sign = 1 if script.observed[t, a] >= expected else -1
            signs.add(sign)
            delta = abs(script.observed[t, a] - expected)
            for b in (a - 1, a, a + 1):
                for y in range(size[b]) if 0 <= b < n else ():
                    if y != sel[b]:
                        event((a, sel[a]), (b, y), sign, delta)
        fractions = fractions or any(0 < count < pair_count[frozenset(p)] for p, count in positive.items())
        for a, report in enumerate(step(nodes, t, script, after_signals=check)):
            if report.beta:
                reset(a)
                betas += 1
    assert signs == {-1, 1} and fractions
    assert (betas > 1 and renewed) if mutation else sum(node.antibody_count for node in nodes) == n * m



# ----- eq. 2(a), 2(c): amounts and the concentration update ----------------------------------------


@pytest.mark.parametrize("term", ["distance", "similarity"])
def test_amounts_and_update_follow_eq2(term: str) -> None:
    cfg = SelfExConfig(n_antibodies=6, antibodies_per_pattern=1, mutation=False, environment_term=term)
    nodes = make_chain(3, 6, seed=21, configs=cfg)
    script = Script.random(3, 3, seed=22)
    start(nodes, script)
    step(nodes, 0, script)  # so that concentrations differ from c_init
    step(nodes, 1, script)
    before = [node.concentrations for node in nodes]
    for k, node in enumerate(nodes):
        node.evaluate(script.observed[2, k])
    signals = [msg for node in nodes for msg in node.signals(2)]
    for node in nodes:
        node.receive_signals([msg for msg in signals if msg.receiver == node.agent_id])
    amounts = [msg for node in nodes for msg in node.amounts(2)]

    # the middle node's sums, from its own copy of each shared cross table and the senders' concentrations
    mid, c = nodes[1], before[1]
    stim, supp = np.zeros(6), np.zeros(6)
    for k in (0, 2):
        to_mid = before[k] @ mid.affinities_from(f"unit_{k}")  # Σ_x r[x→y] c_x, rows x of unit_k
        from_mid = mid.affinities_towards(f"unit_{k}") @ before[k]  # Σ_x r[y→x] c_x, rows y of mid
        sent = {type(msg): msg.amounts for msg in amounts if msg.sender == f"unit_{k}" and msg.receiver == "unit_1"}
        np.testing.assert_allclose(sent[Stimulation], to_mid, rtol=1e-15)
        np.testing.assert_allclose(sent[Suppression], from_mid, rtol=1e-15)
        stim, supp = stim + to_mid, supp + from_mid
    assert stim.any() and supp.any()

    for node in nodes:
        node.receive_amounts([msg for msg in amounts if msg.receiver == node.agent_id])
        node.adapt(script.orientation[2, nodes.index(node)])

    r = mid.affinities()  # r[i→j]; its values against eq. 2(b) by hand: the tests above
    assert r.any()
    rep = mid.repertoire
    d = 2 * (1 - np.abs(rep.conditions @ script.orientation[2, 1]))
    env = 0.5 * (d if term == "distance" else 2 - d) / (1 + rep.energy)
    c_int = 1.0 * c * (r.T @ c) - 0.85 * c * (r @ c) + env - 0.25 * c
    c_ext = 1.0 * c * stim - 0.85 * c * supp + env - 0.25 * c
    a_before = 0.5 - np.log(1 / c - 1)  # invert c = 1/(1 + e^{0.5 − A})
    stimulus = a_before + 0.45 * c_int + 0.55 * c_ext
    np.testing.assert_allclose(mid.concentrations, 1 / (1 + np.exp(0.5 - stimulus)), rtol=1e-10)


# ----- cross tables stay mirrored; mutations --------------------------------------------------------


def test_mirrored_tables_stay_transposes_through_mutations() -> None:
    n, intervals = 5, 12
    configs = [  # tolerance 1: α every interval; 0: (almost) never
        SelfExConfig(n_antibodies=5, antibodies_per_pattern=1, tie_tolerance=tol, k_a=2.0) for tol in (1.0, 0.0, 1.0, 1.0, 0.0)
    ]
    nodes = make_chain(n, 5, seed=31, configs=configs)
    script = Script.random(n, intervals, seed=32)
    start(nodes, script)
    for t in range(intervals):
        step(nodes, t, script, after_signals=assert_mirrored)
    counts = np.array([node.mutation_counts for node in nodes])
    assert counts[:, 1].sum() > 0 and (counts[:, 0] > counts[:, 1]).any(), counts  # β, and α without β
    assert any(nodes[k].affinities_towards(f"unit_{k+1}").any() and nodes[k].affinities_from(f"unit_{k+1}").any()
               for k in range(n - 1))


def exact_tie_node(
    mutation: bool, tie_tolerance: float = 1e-4, second_energy: float = 1.0, k_a: float = 1e12, **config: object
) -> Lymphnode:
    """No neighbours; antibodies 1 and 2 alike but for their actions (the paper's α example)."""
    actions = np.zeros((3, 2, 3))
    actions[1] = [[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
    actions[2] = [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]
    rep = fixed_repertoire([IDENTITY, HALF_Y, HALF_Y], [0.5, 0.25, 0.25], [1.0, 1.0, second_energy], actions)
    cfg = SelfExConfig(n_antibodies=3, antibodies_per_pattern=1, roulette_k=1, mutation=mutation,
                       tie_tolerance=tie_tolerance, k_a=k_a, **config)
    node = Lymphnode("unit_0", rep, ALONE, cfg, np.random.default_rng(5))
    assert node.select_initial(IDENTITY) == 0
    node.evaluate(0.25)  # 0.25 < 0.5: s = −1, δ = 0.25 -> P[0→1] = P[0→2] = 1, r = 1 · 1.25
    node.signals(0)
    node.receive_signals([])
    assert node.amounts(0) == []
    node.receive_amounts([])
    return node


def test_concentration_update_by_hand_and_alpha_paper_example() -> None:
    node = exact_tie_node(mutation=True)
    report = node.adapt(IDENTITY)
    # C_int,0 = −0.85·0.5·(1.25·0.5 + 1.25·0.5) + 0 − 0.25·0.5 = −0.53125 − 0.125 = −0.65625
    # C_ext,0 = 0 + 0 − 0.125;  ΔA_0 = 0.45·(−0.65625) + 0.55·(−0.125) = −0.3640625
    # C_int,1 = 1·0.5·1.25·0.5 + 0.5·2/(1+1) − 0.125 = 0.3125 + 0.375 = 0.6875
    # C_ext,1 = 0.5 − 0.125 = 0.375;  ΔA_1 = 0.45·0.6875 + 0.55·0.375 = 0.515625 (= ΔA_2)
    expected_a = np.array([0.5 - 0.3640625, 1.015625, 1.015625, 0.5])  # the α antibody starts at A = 0.5
    np.testing.assert_allclose(node.concentrations, 1 / (1 + np.exp(0.5 - expected_a)), rtol=1e-14)
    # α: 1 and 2 tie at the top; P (0,0,−1) and (0,1,0) -> (0, 0.5, −0.5); N (1,0,0) and 0 -> (0.5, 0, 0)
    assert (report.alpha, report.beta, report.new_ids, report.alpha_parents) == (True, False, (3,), (1, 2))
    assert report.new_actions == (((0.0, 0.5, -0.5), (0.5, 0.0, 0.0)),)
    assert node.p_beta == pytest.approx(1e-12)  # eq. 3: (4 − 3)/1e12
    assert report.feedback == -1 and report.concentrations == tuple(node.concentrations.tolist())
    assert report.selected == 3
    rep = node.repertoire
    np.testing.assert_array_equal(rep.conditions[3], IDENTITY)  # the current orientation
    assert (rep.expected_distance[3], rep.energy[3], rep.origin[3]) == (0.25, 1.0, ORIGIN_ALPHA)
    assert node.selected == 3 and node.antibody_count == 4 and node.mutation_counts == (1, 0)
    # evaluate's 0 -> 1, 0 -> 2 (1 · 1.25) stay; the α antibody starts with no affinity either way
    np.testing.assert_array_equal(node.affinities(), [[0, 1.25, 1.25, 0], [0] * 4, [0] * 4, [0] * 4])


def test_without_mutation_the_top_is_selected() -> None:
    node = exact_tie_node(mutation=False)
    report = node.adapt(IDENTITY)
    assert not report.alpha and report.selected == node.selected == 1  # first of the tied pair
    assert node.antibody_count == 3 and node.mutation_counts == (0, 0)


@pytest.mark.parametrize(("tolerance", "alpha"), [(1e-4, True), (1e-7, False)])
def test_tie_tolerance(tolerance: float, alpha: bool) -> None:
    # EnC_2 = 1.0001 lowers ΔA_2 by (0.45 + 0.55)·(0.5 − 0.5·2/2.0001) ≈ 2.5e-5, so c_2 by ≈ 5e-6
    node = exact_tie_node(mutation=True, tie_tolerance=tolerance, second_energy=1.0001)
    report = node.adapt(IDENTITY)
    gap = node.concentrations[1] - node.concentrations[2]
    assert 1e-7 < gap < 1e-4
    assert report.alpha is alpha and report.selected == (3 if alpha else 1)


@pytest.mark.parametrize(
    ("tie_on", "tolerance", "alpha"),
    [
        # relative gap of A: ΔA_1 − ΔA_2 = 0.5·(1 − 2/2.0001) ≈ 2.5e-5 over A_1 = 1.015625 ≈ 2.46e-5
        ("stimulus", 1e-4, True), ("stimulus", 1e-5, False), ("stimulus", 0.0, False),
        ("exact", 1.0, False),  # c differ by ≈ 5e-6; the tolerance is not used
        ("concentration", 0.0, False),
    ],
)
def test_tie_modes_on_a_small_gap(tie_on: str, tolerance: float, alpha: bool) -> None:
    node = exact_tie_node(mutation=True, tie_tolerance=tolerance, second_energy=1.0001, tie_on=tie_on)
    report = node.adapt(IDENTITY)
    assert report.alpha is alpha


@pytest.mark.parametrize("tie_on", ["stimulus", "exact", "concentration"])
def test_tie_modes_on_an_exact_tie(tie_on: str) -> None:
    # A_1 = A_2 = 1.015625 exactly: every mode ties them, tolerance 0 included
    report = exact_tie_node(mutation=True, tie_tolerance=0.0, tie_on=tie_on).adapt(IDENTITY)
    assert report.alpha and report.alpha_parents == (1, 2)


@pytest.mark.parametrize(("tie_on", "parents"), [("concentration", (0, 1, 2)), ("exact", (0, 1, 2)),
                                                 ("stimulus", (1, 2))])
def test_saturated_concentrations_tie_unless_judged_on_the_stimulus(tie_on: str, parents: tuple) -> None:
    # A_init = 40: every c is 1.0 in float64. ΔA_0 = 0.45·(−0.85·(1.25 + 1.25) − 0.25) + 0.55·(−0.25) = −1.20625,
    # ΔA_1 = ΔA_2 = 0.45·(1.25 + 0.5 − 0.25) + 0.55·(0.5 − 0.25) = 0.8125: A = 38.79375, 40.8125, 40.8125,
    # all still c = 1.0; relative to 40.8125, A_0 is 4.9 % below (> 1e-4)
    node = exact_tie_node(mutation=True, initial_stimulus=40.0, tie_on=tie_on)
    report = node.adapt(IDENTITY)
    assert report.alpha_parents == parents
    np.testing.assert_array_equal(node.concentrations[:3], [1.0, 1.0, 1.0])


def one_antibody_node(**config: object) -> Lymphnode:
    rep = fixed_repertoire([IDENTITY], [0.25], [1.0])
    cfg = SelfExConfig(n_antibodies=1, antibodies_per_pattern=1, mutation=False, **config)
    node = Lymphnode("unit_0", rep, ALONE, cfg, np.random.default_rng(0))
    node.select_initial(IDENTITY)
    return node


def one_interval(node: Lymphnode, t: int, observed: float):
    feedback = node.evaluate(observed)
    node.signals(t)
    node.receive_signals([])
    node.amounts(t)
    node.receive_amounts([])
    node.adapt(IDENTITY)
    return feedback


@pytest.mark.parametrize(
    ("rule", "after", "second_delta"),
    [
        ("none", [0.25, 0.25], 0.25),  # the seeded 0.25 stays; 2nd δ = |0.5 − 0.25|
        ("last", [0.375, 0.5], 0.125),  # 2nd δ = |0.5 − 0.375|
        ("running_mean", [0.3125, 0.375], 0.1875),  # (0.25 + 0.375)/2, then (0.25 + 0.375 + 0.5)/3; δ = 0.5 − 0.3125
    ],
)
def test_expected_update_of_the_selected(rule: str, after: list[float], second_delta: float) -> None:
    node = one_antibody_node(expected_update=rule)
    first = one_interval(node, 0, 0.375)
    assert (first.sign, first.delta) == (1, 0.125)  # the feedback uses ΔS_exp before the update
    assert node.expected_distances[0] == after[0]
    second = one_interval(node, 1, 0.5)
    assert second.delta == second_delta and node.expected_distances[0] == after[1]
    assert node.repertoire.expected_distance[0] == 0.25  # the value at birth


def force_beta_pair(seed: int, k_a: float) -> tuple[Lymphnode, Lymphnode, Script]:
    """unit_0 ties everything (α every interval), unit_1 never mutates."""
    mutating = SelfExConfig(n_antibodies=4, antibodies_per_pattern=1, tie_tolerance=10.0, k_a=k_a)
    still = SelfExConfig(n_antibodies=4, antibodies_per_pattern=1, mutation=False)
    a, b = make_chain(2, 4, seed=seed, configs=[mutating, still])
    script = Script.random(2, 6, seed=seed + 1)
    start([a, b], script)
    return a, b, script


def test_beta_creates_the_flipped_antibody_and_resets() -> None:
    a, b, script = force_beta_pair(seed=41, k_a=0.01)
    parent = a.selected
    old = a.repertoire
    report, _ = step([a, b], 0, script)
    # eq. 3: M − N = 5 − 4 = 1 -> 1/0.01 clipped to 1
    assert (report.alpha, report.beta, a.p_beta) == (True, True, 1.0)
    assert report.new_ids == (4, 5) and report.alpha_parents == (0, 1, 2, 3) and report.beta_parent == parent
    rep = a.repertoire
    np.testing.assert_allclose(rep.actions[4], old.actions.mean(axis=0))
    np.testing.assert_array_equal(rep.conditions[4], script.orientation[0, 0])
    np.testing.assert_array_equal(rep.conditions[5], old.conditions[parent])
    np.testing.assert_array_equal(rep.actions[5], eq.beta_action(old.actions[parent]))
    assert (rep.expected_distance[5], rep.energy[5]) == (old.expected_distance[parent], old.energy[parent])
    assert (rep.origin[4], rep.origin[5]) == (ORIGIN_ALPHA, ORIGIN_BETA)
    assert report.new_actions[1] == tuple(map(tuple, eq.beta_action(old.actions[parent]).tolist()))
    # reset: c back to 0.5, every affinity zero, the β antibody selected
    assert a.selected == 5 and a.mutation_counts == (1, 1) and a.concentrations_updated is False
    np.testing.assert_array_equal(a.concentrations, np.full(6, 0.5))
    np.testing.assert_array_equal(a.affinities(), np.zeros((6, 6)))
    np.testing.assert_array_equal(a.affinities_towards("unit_1"), np.zeros((6, 4)))
    np.testing.assert_array_equal(a.affinities_from("unit_1"), np.zeros((4, 6)))
    stale = b.affinities_towards("unit_0"), b.affinities_from("unit_0")
    assert stale[0].shape == (4, 4) and (stale[0].any() or stale[1].any())  # b knows nothing yet

    def after(nodes: list[Lymphnode]) -> None:
        # b reset its copy on a's flag: only interval 1's events, each a first one (T = 1, r = 1 + δ one way).
        # a's β antibody x with b's unselected: s = +1 -> they raise towards x, −1 -> x towards them;
        # b's selected y with a's other 5: s = +1 -> they raise towards y, −1 -> y towards them
        x, y = a.selected, b.selected
        b_others, a_others = [i for i in range(4) if i != y], [j for j in range(6) if j != x]
        towards, from_ = np.zeros((4, 6)), np.zeros((6, 4))
        if a.feedback.sign > 0:
            towards[b_others, x] = 1 + a.feedback.delta
        else:
            from_[x, b_others] = 1 + a.feedback.delta
        if b.feedback.sign > 0:
            from_[a_others, y] = 1 + b.feedback.delta
        else:
            towards[y, a_others] = 1 + b.feedback.delta
        np.testing.assert_array_equal(b.affinities_towards("unit_0"), towards)
        np.testing.assert_array_equal(b.affinities_from("unit_0"), from_)
        assert_mirrored(nodes)

    step([a, b], 1, script, after_signals=after)


def test_n_becomes_m_after_beta() -> None:
    for seed in range(50):  # P_β = 1/2 at the first α: find a run where β fires
        a, b, script = force_beta_pair(seed=seed, k_a=2.0)
        if step([a, b], 0, script)[0].beta:
            break
    else:
        pytest.fail("no β in 50 seeds")
    # N := M including the β antibody, so the next α has M − N = 1 and P_β = 1/2 (not 2/2)
    report = step([a, b], 1, script)[0]
    assert report.alpha and a.p_beta == 0.5


def test_reset_flag_announced_once_after_each_beta() -> None:
    a, b, script = force_beta_pair(seed=51, k_a=2.0)
    betas: list[bool] = []
    flags: list[bool] = []
    for t in range(6):
        a.evaluate(script.observed[t, 0])
        b.evaluate(script.observed[t, 1])
        (sig_a,), (sig_b,) = a.signals(t), b.signals(t)
        flags.append(sig_a.reset)
        assert not sig_b.reset
        a.receive_signals([sig_b])
        b.receive_signals([sig_a])
        amt_a, amt_b = a.amounts(t), b.amounts(t)
        a.receive_amounts(amt_b)
        b.receive_amounts(amt_a)
        betas.append(a.adapt(script.orientation[t, 0]).beta)
        b.adapt(script.orientation[t, 1])
    assert flags == [False] + betas[:-1]
    assert True in betas[:-1] and False in betas[:-1]


# ----- decentralisation: locality and the Jacobi update ---------------------------------------------


def test_a_perturbation_travels_one_node_per_interval() -> None:
    n, u, t0, intervals = 7, 3, 3, 8
    cfg = SelfExConfig(n_antibodies=8, antibodies_per_pattern=1)
    script = Script.random(n, intervals, seed=62)
    # the twin sees one other orientation: unit u's q' at the end of interval t0 (its own input only)
    perturbed = Script(script.start, script.observed, script.orientation.copy())
    perturbed.orientation[t0, u] = unit_quaternions(np.random.default_rng(63), 1)[0]
    twins = [make_chain(n, 8, seed=61, configs=cfg) for _ in range(2)]
    history: list[list[list[np.ndarray]]] = [[], []]
    for chain, hist, seen in zip(twins, history, (script, perturbed)):
        start(chain, script)
        for t in range(intervals):
            step(chain, t, seen)
            hist.append([node.concentrations for node in chain])
    for k in range(n):
        same = [np.array_equal(history[0][t][k], history[1][t][k]) for t in range(intervals)]
        first = same.index(False) if False in same else None
        assert first == t0 + abs(k - u), f"node {k}: equal per interval {same}"


def run_schedule(schedule: str, seed: int) -> list:
    """The same chain run canonically, with shuffled phases, or with amounts and adapts interleaved."""
    n, intervals = 5, 10
    cfg = SelfExConfig(n_antibodies=5, antibodies_per_pattern=1, tie_tolerance=0.02, k_a=2.0)
    nodes = make_chain(n, 5, seed=seed, configs=cfg)
    script = Script.random(n, intervals, seed=seed + 1)
    shuffler = np.random.default_rng(seed + 2)
    start(nodes, script)
    trace = []
    for t in range(intervals):
        if schedule == "interleaved":
            reports = interleaved_step(nodes, t, script, shuffler)
        else:
            reports = step(nodes, t, script, shuffle=shuffler if schedule == "shuffled" else None)
        tables = [[node.affinities().tolist()]
                  + [r.tolist() for nb in node.neighbours for r in (node.affinities_towards(nb), node.affinities_from(nb))]
                  for node in nodes]
        trace.append((reports, [node.concentrations.tolist() for node in nodes], tables))
    return trace


def interleaved_step(
    nodes: list[Lymphnode], t: int, script: Script, shuffler: np.random.Generator
) -> list[IntervalReport]:
    """Each node adapts as soon as its neighbours' amounts are in, before others send theirs."""
    index = {node.agent_id: k for k, node in enumerate(nodes)}
    for k in shuffler.permutation(len(nodes)):
        nodes[k].evaluate(script.observed[t, k])
    signals = by_bytes([m for node in nodes for m in node.signals(t)])
    for k in shuffler.permutation(len(nodes)):
        nodes[k].receive_signals([m for m in signals if m.receiver == nodes[k].agent_id])
    inbox: dict[int, list[Message]] = defaultdict(list)
    sent: set[int] = set()
    reports: dict[int, IntervalReport] = {}
    for k in shuffler.permutation(len(nodes)):
        for msg in by_bytes(nodes[k].amounts(t)):
            inbox[index[msg.receiver]].append(msg)
        sent.add(k)
        for j in sorted(sent - set(reports)):
            if all(index[nb] in sent for nb in nodes[j].neighbours):
                nodes[j].receive_amounts(inbox[j])
                reports[j] = nodes[j].adapt(script.orientation[t, j])
    return [reports[k] for k in range(len(nodes))]


def test_visiting_order_does_not_matter() -> None:
    canonical = run_schedule("canonical", seed=71)
    assert sum(r.alpha for reports, _, _ in canonical for r in reports) > 0  # mutations are part of the run
    assert run_schedule("shuffled", seed=71) == canonical
    assert run_schedule("interleaved", seed=71) == canonical


# ----- protocol checks --------------------------------------------------------------------------------


def test_calls_out_of_order_are_refused() -> None:
    a, b = make_chain(2, 3, seed=81, configs=SelfExConfig(n_antibodies=3, antibodies_per_pattern=1))
    with pytest.raises(RuntimeError, match="select_initial"):
        a.evaluate(0.1)
    with pytest.raises(RuntimeError, match="no antibody selected"):
        a.action(0)
    a.select_initial(IDENTITY)
    with pytest.raises(RuntimeError, match="evaluate"):
        a.select_initial(IDENTITY)
    a.evaluate(0.1)
    with pytest.raises(RuntimeError, match="signals"):
        a.amounts(0)
    a.signals(0)
    with pytest.raises(RuntimeError, match="receive_signals"):
        a.adapt(IDENTITY)


def signalled_pair() -> tuple[Lymphnode, Lymphnode, list[Message], list[Message]]:
    a, b = make_chain(2, 3, seed=91, configs=SelfExConfig(n_antibodies=3, antibodies_per_pattern=1))
    for node in (a, b):
        node.select_initial(IDENTITY)
        node.evaluate(0.2)
    return a, b, a.signals(4), b.signals(4)


def test_foreign_or_missing_signals_are_refused() -> None:
    a, _, _, from_b = signalled_pair()
    (sig,) = from_b
    stranger = Stimulation("unit_7", "unit_0", 4, "signal", antibody=0, delta=0.1, antibody_count=3)
    wrong_interval = Stimulation("unit_1", "unit_0", 3, "signal", antibody=0, delta=0.1, antibody_count=3)
    bad_id = Stimulation("unit_1", "unit_0", 4, "signal", antibody=3, delta=0.1, antibody_count=3)
    for messages, match in [
        ([sig, stranger], "from unit_7, not a neighbour"),
        ([], "expected one signal"),
        ([sig, sig], "expected one signal"),
        ([wrong_interval], "interval 4"),
        ([bad_id], "selected antibody 3 of 3"),
    ]:
        with pytest.raises(MessageError, match=match):
            a.receive_signals(messages)
    a.receive_signals(from_b)  # a refused batch leaves the node ready for the right one


def test_amounts_of_the_wrong_length_are_refused() -> None:
    a, b, from_a, from_b = signalled_pair()
    a.receive_signals(from_b)
    b.receive_signals(from_a)
    a.amounts(4)
    good = b.amounts(4)
    short = [type(m)(m.sender, m.receiver, m.interval, "amounts", amounts=m.amounts[:2]) for m in good]
    with pytest.raises(MessageError, match="2 amounts for 3 antibodies"):
        a.receive_amounts(short)
    with pytest.raises(MessageError, match="one Stimulation and one Suppression"):
        a.receive_amounts(good[:1])
    a.receive_amounts(good)


def test_constructor_checks() -> None:
    rep = random_repertoire(np.random.default_rng(0), 4)
    with pytest.raises(ValueError, match="n_antibodies is 50"):
        Lymphnode("unit_0", rep, ALONE, SelfExConfig(), np.random.default_rng(0))
    cfg = SelfExConfig(n_antibodies=4, antibodies_per_pattern=1)
    with pytest.raises(TopologyError, match="unknown agent 'unit_5'"):
        Lymphnode("unit_5", rep, ALONE, cfg, np.random.default_rng(0))
    node = Lymphnode("c", rep, ChainTopology(["b", "c", "a"]), cfg, np.random.default_rng(0))
    assert node.neighbours == ("b", "a")  # the chain's order, not the ids' string order



# ----- what mutation testing found untested (docs/reliability.md) ---------------------------------


@pytest.mark.parametrize("observed", [-0.1, math.nan, math.inf])
def test_evaluate_refuses_a_negative_or_non_finite_distance(observed: float) -> None:
    node = Lymphnode("unit_0", fixed_repertoire([IDENTITY], [0.5], [1.0]), ALONE,
                     SelfExConfig(n_antibodies=1, antibodies_per_pattern=1), np.random.default_rng(0))
    node.select_initial(IDENTITY)
    with pytest.raises(ValueError, match="observed_distance must be finite and >= 0"):
        node.evaluate(observed)
    assert node.evaluate(0.0).sign == -1  # refused without a step taken: evaluate is still next


@pytest.mark.parametrize("orientation", [[math.nan, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, math.inf], [1.0, 1.0, 0.0, 0.0],
                                         [1.0, 0.0, 0.0]])
def test_an_orientation_that_is_not_a_finite_unit_quaternion_is_refused(orientation) -> None:
    node = exact_tie_node(mutation=True)
    with pytest.raises(ValueError, match="finite unit quaternion"):
        node.adapt(orientation)
    fresh = Lymphnode("unit_0", fixed_repertoire([IDENTITY], [0.5], [1.0]), ALONE,
                      SelfExConfig(n_antibodies=1, antibodies_per_pattern=1), np.random.default_rng(0))
    with pytest.raises(ValueError, match="finite unit quaternion"):
        fresh.select_initial(orientation)


def test_every_beta_mutation_is_counted() -> None:
    a, b, script = force_beta_pair(seed=41, k_a=0.01)  # P_β = 1 at every α
    reports = [step([a, b], t, script)[0] for t in range(3)]
    assert [r.beta for r in reports] == [True, True, True]
    assert a.mutation_counts == (3, 3)


def test_concentrations_are_marked_updated_after_adapt_without_beta() -> None:
    node = exact_tie_node(mutation=False)
    assert not node.concentrations_updated
    node.adapt(IDENTITY)
    assert node.concentrations_updated


def test_the_report_without_mutation_names_no_new_antibody() -> None:
    report = exact_tie_node(mutation=False).adapt(IDENTITY)
    assert report.selected == 1
    assert (report.alpha, report.beta, report.new_ids, report.alpha_parents, report.beta_parent,
            report.new_actions) == (False, False, (), (), None, ())


def test_ties_among_the_nearest_keep_the_repertoires_order() -> None:
    # 17 antibodies (past numpy's small-array insertion sort): HALF_Y at 0, 3, 6, ..., IDENTITY elsewhere.
    # The 3 nearest to IDENTITY, in order, are 1, 2, 4 (a stable sort); only 4 has a non-zero fitness.
    conditions = [HALF_Y if i % 3 == 0 else IDENTITY for i in range(17)]
    expected = [0.5 if i == 4 else 0.0 for i in range(17)]
    rep = fixed_repertoire(conditions, expected, [1.0] * 17)
    cfg = SelfExConfig(n_antibodies=17, antibodies_per_pattern=1, roulette_k=3)
    chosen = {Lymphnode("unit_0", rep, ALONE, cfg, np.random.default_rng(seed)).select_initial(IDENTITY)
              for seed in range(20)}
    assert chosen == {4}


def test_drop_neighbour_forgets_it_and_keeps_the_other_edge() -> None:
    nodes = make_chain(3, 4, seed=3, configs=SelfExConfig(n_antibodies=4, antibodies_per_pattern=1))
    script = Script.random(3, 2, seed=4)
    start(nodes, script)
    step(nodes, 0, script)
    middle = nodes[1]
    kept = middle.affinities_towards("unit_2"), middle.affinities_from("unit_2")
    assert kept[0].any() or kept[1].any()
    middle.drop_neighbour("unit_0")
    assert middle.neighbours == ("unit_2",)
    for read in (middle.affinities_towards, middle.affinities_from):
        with pytest.raises(ValueError, match="'unit_0' is not a neighbour"):
            read("unit_0")
    np.testing.assert_array_equal(middle.affinities_towards("unit_2"), kept[0])
    np.testing.assert_array_equal(middle.affinities_from("unit_2"), kept[1])
    assert_mirrored(nodes[1:])
    middle.evaluate(script.observed[1, 1])
    assert [m.receiver for m in middle.signals(1)] == ["unit_2"]
    with pytest.raises(ValueError, match="'unit_0' is not a neighbour"):
        middle.drop_neighbour("unit_0")


def test_a_shrinking_neighbour_and_amounts_for_another_interval_are_named() -> None:
    a, _, _, from_b = signalled_pair()
    a.receive_signals(from_b)
    with pytest.raises(ValueError, match="^unit_0: amounts for interval 5, signals were for 4$"):
        a.amounts(5)
    nodes = make_chain(2, 3, seed=5, configs=SelfExConfig(n_antibodies=3, antibodies_per_pattern=1, mutation=False))
    script = Script.random(2, 2, seed=6)
    start(nodes, script)
    step(nodes, 0, script)  # unit_0 now knows unit_1's 3 antibodies
    nodes[0].evaluate(script.observed[1, 0])
    nodes[0].signals(1)
    fewer = Stimulation("unit_1", "unit_0", 1, "signal", antibody=0, delta=0.1, antibody_count=2)
    with pytest.raises(MessageError, match="^unit_0: unit_1 announced 2 antibodies, fewer than before$"):
        nodes[0].receive_signals([fewer])


def test_one_pair_event_counts_the_selected_with_every_other_antibody_never_with_itself() -> None:
    node = exact_tie_node(mutation=False)  # one evaluate, x = 0 of 3 antibodies
    # T[x, y] = T[y, x] = 1 for y = 1, 2; T[0, 0] stays 0 (the diagonal is not a pair), as does T[1, 2]
    np.testing.assert_array_equal(node._pair_count, [[0, 1, 1], [1, 0, 0], [1, 0, 0]])


def test_stimulus_ties_are_judged_relative_to_the_top() -> None:
    # A_init = 40 (see the saturated test): A_1 = 40.8125; EnC_2 = 1.004 lowers A_2 by 1 − 1/1.002 ≈ 9.98e-4.
    # Relative bound 40.8125 · (1 − 1e-4) = 40.8084 ties A_2 (40.8115); an absolute one, 40.8124, would not
    node = exact_tie_node(mutation=True, initial_stimulus=40.0, second_energy=1.004, tie_on="stimulus")
    report = node.adapt(IDENTITY)
    assert report.alpha and report.alpha_parents == (1, 2)


class _Draw:
    """A generator whose every ``random()`` is ``value``: the β draw at the bound."""

    def __init__(self, value: float) -> None:
        self.value = value

    def random(self) -> float:
        return self.value


@pytest.mark.parametrize(("draw", "beta"), [(0.5, False), (math.nextafter(0.5, 0.0), True)])
def test_beta_fires_when_the_draw_is_below_p_beta_only(draw: float, beta: bool) -> None:
    node = exact_tie_node(mutation=True, tie_tolerance=0.0, k_a=2.0)  # α adds the 4th: P_β = (4 − 3)/2 = 0.5
    node._rng = _Draw(draw)  # type: ignore[assignment]  # the β draw is the only one left
    report = node.adapt(IDENTITY)
    assert node.p_beta == 0.5 and report.alpha and report.beta is beta


def test_an_alpha_antibody_starts_its_running_mean_from_one_value() -> None:
    node = exact_tie_node(mutation=True, tie_tolerance=0.0, expected_update="running_mean")
    report = node.adapt(IDENTITY)
    assert report.new_ids == (3,) and node.selected == 3 and node.expected_distances[3] == 0.25  # the tied's mean
    node.evaluate(0.75)
    assert node.expected_distances[3] == 0.5  # (0.25 · 1 + 0.75) / 2: ΔS_exp counts as one observation


def test_a_new_node_has_no_feedback_and_no_p_beta_yet() -> None:
    node = Lymphnode("unit_0", random_repertoire(np.random.default_rng(0), 2), ALONE,
                     SelfExConfig(n_antibodies=2, antibodies_per_pattern=1), np.random.default_rng(0))
    assert node.feedback is None and node.p_beta is None
