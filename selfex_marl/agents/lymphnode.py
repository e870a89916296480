"""One unit's immune network: the SelfEx lymphnode (Algorithm 1, eq. 1-3; ``docs/selfex.md``).

A :class:`Lymphnode` knows only its own antibodies, its own observations and the
messages of its chain neighbours; it holds no reference to another node or to the
simulator. A runner drives every node through one interval in this order, each step
for all nodes before the next where messages are involved:

1. ``select_initial(q)`` - first interval only: roulette on eq. 1(b) among the nearest.
2. ``action(phase)`` - the selected antibody's force for phase P (0) or N (1).
3. ``evaluate(ΔS_o)`` - feedback s, δ; internal pair events.
4. ``signals(t)`` -> deliver -> ``receive_signals(msgs)`` - cross pair events (Figure 4).
5. ``amounts(t)`` -> deliver -> ``receive_amounts(msgs)`` - affinity-weighted sums.
6. ``adapt(q)`` - eq. 2 update, α / β mutations (eq. 3), next selection.

Calls out of this order raise ``RuntimeError``. Amounts are computed from the
concentrations of the end of the interval before any node adapts (a Jacobi update), so
the order in which nodes are visited does not matter.

Affinities are counters (a choice, ``docs/selfex.md``). Internally, for antibodies i, j
of this node: ``T[i, j]`` pair events (symmetric), ``D[i, j]`` δ of the last one,
``P[i, j]`` = P[i→j]. Towards each neighbour an edge table indexed [own i, neighbour j]
holds T, D and ``P_out`` = P[i→j]; ``P_in`` = P[j→i] is ``T − P_out``, since every cross
pair event raises exactly one of the two. The neighbour keeps the same table transposed
(its P_out is our P_in), updated from the same signals with the same operations, so the
two copies are exactly equal. The public reading is the affinities
themselves: :meth:`Lymphnode.affinities` (internal) and :meth:`Lymphnode.affinities_towards`
/ :meth:`Lymphnode.affinities_from` (external), all indexed [from, to].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfex_marl.agents import equations as eq
from selfex_marl.agents.antibody import ORIGIN_ALPHA, ORIGIN_BETA, Repertoire
from selfex_marl.agents.config import SelfExConfig
from selfex_marl.agents.link import IntervalReport
from selfex_marl.messaging.bus import ChainTopology
from selfex_marl.messaging.messages import (
    Message,
    MessageError,
    Stimulation,
    Suppression,
)

_UNIT_NORM_TOLERANCE = 1e-6

@dataclass(frozen=True, slots=True)
class Feedback:
    """The evaluation of the selected antibody in one interval (Algorithm 1, EVALUATE)."""

    sign: int
    """+1 if ΔS_o >= ΔS_exp of the selected antibody, else -1."""
    delta: float
    """δ = |ΔS_o − ΔS_exp|."""


class _EdgeCounters(NamedTuple):
    """The cross-pair counters towards one neighbour, indexed [own i, neighbour j].

    The node updates its own tables' arrays in place; :meth:`Lymphnode.affinities_towards`
    and :meth:`Lymphnode.affinities_from` read them.
    """

    pair_count: NDArray[np.float64]
    """T[i, j]."""
    last_delta: NDArray[np.float64]
    """D[i, j]."""
    positive_out: NDArray[np.float64]
    """P[i→j]: own antibody i towards the neighbour's j."""

    @property
    def positive_in(self) -> NDArray[np.float64]:
        """P[j→i], the neighbour's antibody j towards own i: T − P_out (exact in float64), a new array."""
        return self.pair_count - self.positive_out

    @classmethod
    def zeros(cls, rows: int, cols: int) -> _EdgeCounters:
        return cls(*(np.zeros((rows, cols)) for _ in range(3)))

    def resized(self, rows: int, cols: int) -> _EdgeCounters:
        """Returns the table padded with zeros to (rows, cols) (itself if it fits); counts never shrink."""
        if self.pair_count.shape == (rows, cols):
            return self
        return _EdgeCounters(*(_pad(a, rows, cols) for a in self))

    def own_event(self, x: int, neighbour_selected: int, feedback: Feedback) -> None:
        """Own selected x with feedback vs every unselected antibody of the neighbour."""
        # s = +1: the neighbour's y raise affinity to x (P_in, counted by T alone); s = -1: x raises it towards them
        positive = None if feedback.sign > 0 else self.positive_out[x]
        _event(self.pair_count[x], self.last_delta[x], positive, neighbour_selected, feedback.delta)

    def neighbour_event(self, z: int, own_selected: int, feedback: Feedback) -> None:
        """The neighbour's selected z with feedback vs every unselected own antibody."""
        positive = self.positive_out[:, z] if feedback.sign > 0 else None
        _event(self.pair_count[:, z], self.last_delta[:, z], positive, own_selected, feedback.delta)


def _event(pair_count: NDArray, last_delta: NDArray, positive: NDArray | None, excluded: int, delta: float) -> None:
    """One pair event between a selected antibody and every entry of these views but ``excluded``.

    ``positive`` is the P_out view to raise, or None when the event raises P_in (T − P_out).
    Whole-view updates and one correction are much faster than boolean-mask indexing.
    """
    kept = last_delta[excluded]
    pair_count += 1
    last_delta[:] = delta
    pair_count[excluded] -= 1
    last_delta[excluded] = kept
    if positive is not None:
        positive += 1
        positive[excluded] -= 1


class Lymphnode:
    """The immune network of one unit: internal network plus its edges to the neighbours.

    Args:
        agent_id: this unit's agent id, e.g. ``"unit_3"``.
        repertoire: the seeded antibodies, ``selfex.n_antibodies`` of them.
        chain: the chain of agent ids: the node's neighbours and their order (ids only).
        selfex: the constants.
        rng: the node's own generator: roulette of the first selection and β draws.

    Raises:
        ValueError: wrong repertoire size.
        TopologyError: ``agent_id`` is not in ``chain``.
    """

    def __init__(
        self,
        agent_id: str,
        repertoire: Repertoire,
        chain: ChainTopology,
        selfex: SelfExConfig,
        rng: np.random.Generator,
    ) -> None:
        if len(repertoire) != selfex.n_antibodies:
            raise ValueError(
                f"{agent_id}: repertoire has {len(repertoire)} antibodies, selfex.n_antibodies is {selfex.n_antibodies}"
            )
        self._agent_id = agent_id
        # lower chain index first: the order of processing and of the outgoing messages
        self._neighbours = chain.neighbours(agent_id)
        self._selfex = selfex
        self._rng = rng
        self._repertoire = repertoire
        self._expected = repertoire.expected_distance.copy()  # ΔS_exp now; the repertoire keeps it at birth
        self._observations = np.ones(len(repertoire))  # values averaged in each ΔS_exp
        self._initial_count = len(repertoire)  # N of eq. 3
        self._selected: int | None = None
        self._feedback: Feedback | None = None
        self._reset_pending = False  # β since the last signals
        self._mutations = [0, 0]
        self._p_beta: float | None = None
        self._interval = -1
        self._next = "select_initial"
        # eq. 2(a)'s sums, (2, M): row 0 over own antibodies (adapt), row 1 over the neighbours' (receive_amounts)
        self._stimulation = self._suppression = np.zeros((2, 0))
        self._edges = {nb: _EdgeCounters.zeros(len(repertoire), 0) for nb in self.neighbours}
        self._reset_network()

    # ----- read-only views -------------------------------------------------------------

    @property
    def agent_id(self) -> str:
        """This unit's agent id."""
        return self._agent_id

    @property
    def neighbours(self) -> tuple[str, ...]:
        """The neighbours' agent ids, lower chain index first."""
        return self._neighbours

    @property
    def repertoire(self) -> Repertoire:
        """The antibodies (an immutable value)."""
        return self._repertoire

    @property
    def expected_distances(self) -> NDArray[np.float64]:
        """A copy of ΔS_exp per antibody now (``Repertoire.expected_distance`` is the value at birth)."""
        return self._expected.copy()

    @property
    def antibody_count(self) -> int:
        """M, the current number of antibodies."""
        return len(self._repertoire)

    @property
    def selected(self) -> int | None:
        """Id of the selected antibody; None before :meth:`select_initial`."""
        return self._selected

    @property
    def concentrations(self) -> NDArray[np.float64]:
        """A copy of c per antibody."""
        return self._concentration.copy()

    @property
    def concentrations_updated(self) -> bool:
        """Whether eq. 2 has updated the concentrations since the start or the last β reset."""
        return self._updated

    @property
    def feedback(self) -> Feedback | None:
        """The feedback of the last :meth:`evaluate`."""
        return self._feedback

    @property
    def p_beta(self) -> float | None:
        """P_β of eq. 3 that the last α mutation drew β against; None before any α."""
        return self._p_beta

    @property
    def mutation_counts(self) -> tuple[int, int]:
        """How many (α, β) mutations happened so far."""
        return self._mutations[0], self._mutations[1]

    def affinities(self) -> NDArray[np.float64]:
        """Eq. 2(b) over the internal network: ``r[i, j]`` = r[i→j] between own antibodies.

        A new (M, M) array, row the antibody that holds the affinity, column its target;
        the values :meth:`adapt` uses. 0 on the diagonal and wherever i and j never formed
        a pair event (since the start or the last β reset).
        """
        return eq.affinity(self._positive, self._pair_count, self._last_delta)

    def affinities_towards(self, neighbour: str) -> NDArray[np.float64]:
        """Eq. 2(b) over the external network: ``r[i, j]`` = r[i→j], own i towards ``neighbour``'s j.

        A new (M, M_neighbour) array; ``neighbour.affinities_from(self)`` gives the same
        values (both ends keep mirrored copies). The Stimulation amounts sent to
        ``neighbour`` are ``c @ r``.

        Raises:
            ValueError: ``neighbour`` is not a current neighbour.
        """
        table = self._edge(neighbour)
        return eq.affinity(table.positive_out, table.pair_count, table.last_delta)

    def affinities_from(self, neighbour: str) -> NDArray[np.float64]:
        """Eq. 2(b) over the external network: ``r[j, i]`` = r[j→i], ``neighbour``'s j towards own i.

        A new (M_neighbour, M) array, row the neighbour's antibody; equal to
        ``neighbour.affinities_towards(self)``. The Suppression amounts sent to
        ``neighbour`` are ``r @ c``.

        Raises:
            ValueError: ``neighbour`` is not a current neighbour.
        """
        table = self._edge(neighbour)
        return eq.affinity(table.positive_in, table.pair_count, table.last_delta).T  # the table is [own, neighbour]

    def drop_neighbour(self, neighbour: str) -> None:
        """Forgets ``neighbour`` for the rest of the run: its link was lost (a fault).

        From the next message on, nothing is sent to or expected from it and its cross
        affinities are gone; what it already contributed (applied signals, received amounts) stays.
        The edge tables towards the other neighbours are not touched, so each stays the
        mirror of that neighbour's copy. Allowed at any step of the cycle.

        Raises:
            ValueError: ``neighbour`` is not a current neighbour.
        """
        self._edge(neighbour)
        self._neighbours = tuple(nb for nb in self._neighbours if nb != neighbour)
        del self._edges[neighbour]

    # ----- the interval ----------------------------------------------------------------

    def select_initial(self, orientation: ArrayLike) -> int:
        """Eq. 1: roulette on f among the ``roulette_k`` nearest antibodies to ``orientation``.

        Uniform among them when every f is 0. Only for the first interval.

        Returns:
            The selected antibody id.
        """
        self._expect("select_initial")
        rep = self._repertoire
        distance = eq.orientation_distance(rep.conditions, _quaternion(orientation))  # eq. 1(a)
        k = len(rep) if self._selfex.roulette_k is None else min(self._selfex.roulette_k, len(rep))
        nearest = np.argsort(distance, kind="stable")[:k]
        f = eq.fitness(rep.expected_distance[nearest], rep.energy[nearest])  # eq. 1(b)
        total = f.sum()
        self._selected = int(nearest[self._rng.choice(k, p=f / total if total > 0 else None)])
        self._next = "evaluate"
        return self._selected

    def action(self, phase: int) -> NDArray[np.float64]:
        """A copy of the selected antibody's (3,) force for phase 0 (P) or 1 (N), paper frame."""
        if self._selected is None:
            raise RuntimeError(f"{self.agent_id}: no antibody selected yet; call select_initial() first")
        if phase not in (0, 1):
            raise ValueError(f"phase must be 0 (P) or 1 (N), got {phase!r}")
        return self._repertoire.actions[self._selected, phase].copy()

    def evaluate(self, observed_distance: float) -> Feedback:
        """Feedback of the selected antibody for ΔS_o; applies the internal pair events.

        The selected x and every other antibody y form a pair event: T, D updated; s = +1
        raises P[y→x], s = -1 raises P[x→y]. Then x's ΔS_exp is updated by
        ``selfex.expected_update`` (after the feedback, which uses the value before).
        """
        self._expect("evaluate")
        if not math.isfinite(observed_distance) or observed_distance < 0:
            raise ValueError(f"observed_distance must be finite and >= 0, got {observed_distance!r}")
        x = self._selected
        expected = float(self._expected[x])
        self._feedback = Feedback(1 if observed_distance >= expected else -1, abs(float(observed_distance) - expected))
        if self._selfex.expected_update != "none":  # a choice: the paper never updates ΔS_exp
            self._expected[x] = eq.update_expected(
                expected, float(observed_distance), int(self._observations[x]), self._selfex.expected_update)
            self._observations[x] += 1
        delta = self._feedback.delta
        pair, last, positive = self._pair_count, self._last_delta, self._positive
        kept = last[x, x]  # x is not paired with itself: whole row and column, then undo (x, x)
        pair[x] += 1
        pair[:, x] += 1
        pair[x, x] -= 2
        last[x] = delta
        last[:, x] = delta
        last[x, x] = kept
        if self._feedback.sign > 0:
            positive[:, x] += 1
        else:
            positive[x] += 1
        positive[x, x] -= 1
        self._next = "signals"
        return self._feedback

    def signals(self, interval: int) -> list[Message]:
        """Signal round: to each neighbour a Stimulation (s = +1) or Suppression (s = -1)."""
        self._expect("signals")
        kind = Stimulation if self._feedback.sign > 0 else Suppression
        out: list[Message] = [
            kind(
                sender=self.agent_id,
                receiver=nb,
                interval=interval,
                round="signal",
                antibody=self._selected,
                delta=self._feedback.delta,
                antibody_count=self.antibody_count,
                reset=self._reset_pending,
            )
            for nb in self.neighbours
        ]
        self._interval = interval
        self._reset_pending = False
        self._next = "receive_signals"
        return out

    def receive_signals(self, messages: Sequence[Message]) -> None:
        """Applies the neighbours' signals: resets, growth, then both cross pair events.

        Raises:
            MessageError: not exactly one signal of this interval from each neighbour, or
                an inconsistent antibody count or id.
        """
        self._expect("receive_signals")
        inbox = self._inbox(messages, "signal")
        for nb in self.neighbours:
            if len(inbox[nb]) != 1:
                raise MessageError(f"{self.agent_id}: expected one signal from {nb}, got {len(inbox[nb])}")
            msg = inbox[nb][0]
            if msg.antibody_count < self._edges[nb].pair_count.shape[1]:
                raise MessageError(f"{self.agent_id}: {nb} announced {msg.antibody_count} antibodies, fewer than before")
            if not 0 <= msg.antibody < msg.antibody_count:
                raise MessageError(f"{self.agent_id}: {nb} selected antibody {msg.antibody} of {msg.antibody_count}")
        x = self._selected
        for nb in self.neighbours:
            msg = inbox[nb][0]
            if msg.reset:  # the neighbour reset its network: our mirrored entries for it too
                self._edges[nb] = _EdgeCounters.zeros(self.antibody_count, msg.antibody_count)
            table = self._edges[nb] = self._edges[nb].resized(self.antibody_count, msg.antibody_count)
            theirs = Feedback(1 if isinstance(msg, Stimulation) else -1, msg.delta)
            # the two events touch disjoint cells (row x but (x, z); column z but (x, z)),
            # so their order cannot change a value: both sides' copies stay equal
            table.own_event(x, msg.antibody, self._feedback)
            table.neighbour_event(msg.antibody, x, theirs)
        self._next = "amounts"

    def amounts(self, interval: int) -> list[Message]:
        """Amounts round: to each neighbour, for each of its antibodies y, a Stimulation
        with Σ_x r[x→y] c_x and a Suppression with Σ_x r[y→x] c_x over own x.

        Uses the concentrations before this interval's update (Jacobi).
        """
        self._expect("amounts")
        if interval != self._interval:
            raise ValueError(f"{self.agent_id}: amounts for interval {interval}, signals were for {self._interval}")
        out: list[Message] = []
        c = self._concentration
        for nb in self.neighbours:
            table = self._edges[nb]
            # eq. 2(b), both [own x, neighbour's y]: r[x→y] and r[y→x]
            towards, from_ = eq.affinities((table.positive_out, table.positive_in), table.pair_count, table.last_delta)
            common = {"sender": self.agent_id, "receiver": nb, "interval": interval, "round": "amounts"}
            out.append(Stimulation(**common, amounts=tuple((c @ towards).tolist())))  # Σ_x r[x→y] c_x
            out.append(Suppression(**common, amounts=tuple((c @ from_).tolist())))  # Σ_x r[y→x] c_x
        self._next = "receive_amounts"
        return out

    def receive_amounts(self, messages: Sequence[Message]) -> None:
        """Stores the summed external stimulation and suppression sums for :meth:`adapt`.

        Raises:
            MessageError: not one Stimulation and one Suppression of this interval from
                each neighbour, or a length other than this node's antibody count.
        """
        self._expect("receive_amounts")
        inbox = self._inbox(messages, "amounts")
        stimulation, suppression = np.zeros((2, self.antibody_count)), np.zeros((2, self.antibody_count))
        for nb in self.neighbours:  # fixed order: the same float sums whatever the delivery order
            kinds = sorted(type(m).TYPE for m in inbox[nb])
            if kinds != ["Stimulation", "Suppression"]:
                raise MessageError(f"{self.agent_id}: expected one Stimulation and one Suppression from {nb}, got {kinds}")
            for msg in inbox[nb]:
                if len(msg.amounts) != self.antibody_count:
                    raise MessageError(
                        f"{self.agent_id}: {nb} sent {len(msg.amounts)} amounts for {self.antibody_count} antibodies"
                    )
                if isinstance(msg, Stimulation):
                    stimulation[1] += msg.amounts
                else:
                    suppression[1] += msg.amounts
        self._stimulation, self._suppression = stimulation, suppression
        self._next = "adapt"

    def adapt(self, orientation: ArrayLike) -> IntervalReport:
        """Eq. 2 update of the concentrations, then α / β (eq. 3) and the next selection.

        Returns:
            The interval's account: the next selection, the feedback sign of the tested
            antibody, the concentrations after the update and what α / β made.

        α is checked on the updated concentrations only, never on the all-equal initial
        or freshly reset ones.

        Args:
            orientation: the unit's orientation q' at the end of the interval.
        """
        self._expect("adapt")
        cfg, rep, c = self._selfex, self._repertoire, self._concentration
        q = _quaternion(orientation)
        r = self.affinities()  # eq. 2(b), r[i→j]
        distance = eq.orientation_distance(rep.conditions, q)  # eq. 1(a)
        terms = {
            "concentration": c, "distance": distance, "energy": rep.energy, "k_p": cfg.k_p,
            "k_n": cfg.k_n, "k_env": cfg.k_env, "k_decay": cfg.k_decay, "environment_term": cfg.environment_term,
            "energy_scaled_gain": cfg.energy_scaled_gain,
        }
        stimulation, suppression = self._stimulation, self._suppression  # row 1: the received sums
        np.matmul(r.T, c, out=stimulation[0])  # Σ_j r[j→i] c_j over own j
        np.matmul(r, c, out=suppression[0])  # Σ_k r[i→k] c_k over own k
        # eq. 2(a), one call for both rows: over own antibodies (C_int) and over the
        # neighbours' (C_ext: the received sums times own c_i inside)
        c_int, c_ext = eq.concentration_rate(stimulation, suppression, **terms)
        self._stimulus = self._stimulus + eq.combined_rate(c_int, c_ext, cfg.k_int, cfg.k_ext)  # eq. 2(c)
        self._concentration = eq.squash(self._stimulus)
        self._updated = True
        self._next = "evaluate"
        return self._meta_dynamics(q)

    # ----- internals -------------------------------------------------------------------

    def _meta_dynamics(self, q: NDArray[np.float64]) -> IntervalReport:
        """α when the top concentration is tied, β inside it with P_β (eq. 3); selection."""
        tied = self._tied()
        if not self._selfex.mutation or len(tied) < 2:
            self._selected = int(self._concentration.argmax())
            return self._report()
        rep, last = self._repertoire, self._selected
        alpha = self._add(  # condition = current orientation, the rest averaged over the tied
            q, eq.alpha_action(rep.actions[tied]), self._expected[tied].mean(),
            rep.energy[tied].mean(), ORIGIN_ALPHA,
        )
        self._mutations[0] += 1
        p_beta = eq.beta_probability(self.antibody_count, self._initial_count, self._selfex.k_a)  # eq. 3
        self._p_beta = p_beta
        new_ids = (alpha,)
        beta_parent = None
        if self._rng.random() < p_beta:
            beta_parent = last
            beta = self._add(  # condition and utility of the last selected, its action mutated
                rep.conditions[last], eq.beta_action(rep.actions[last]), self._expected[last],
                rep.energy[last], ORIGIN_BETA,
            )
            new_ids = (alpha, beta)
            self._mutations[1] += 1
            self._initial_count = self.antibody_count  # N := M
            self._reset_network()
            self._reset_pending = True
        self._selected = new_ids[-1]
        actions = tuple(tuple(tuple(phase) for phase in self._repertoire.actions[i].tolist()) for i in new_ids)
        return self._report(alpha=True, beta=beta_parent is not None, new_ids=new_ids,
                            alpha_parents=tuple(tied.tolist()), beta_parent=beta_parent, new_actions=actions)

    def _report(self, **mutations: object) -> IntervalReport:
        """The interval's :class:`IntervalReport`, with what α / β made (none by default)."""
        return IntervalReport(selected=self._selected, feedback=self._feedback.sign,
                              concentrations=tuple(self._concentration.tolist()), **mutations)

    def _tied(self) -> NDArray[np.intp]:
        """The antibodies at the top "concentration level" (α's trigger), by ``selfex.tie_on``."""
        cfg = self._selfex
        if cfg.tie_on == "exact":
            return eq.tied_at_top(self._concentration, 0.0)
        if cfg.tie_on == "stimulus":
            return eq.tied_at_top(self._stimulus, cfg.tie_tolerance, relative=True)
        return eq.tied_at_top(self._concentration, cfg.tie_tolerance)

    def _add(self, condition: ArrayLike, action: ArrayLike, expected_distance: float, energy: float, origin: int) -> int:
        """Appends an antibody with A = initial_stimulus and zero counters; returns its id."""
        self._repertoire = self._repertoire.append(condition, action, float(expected_distance), float(energy), origin)
        m = self.antibody_count
        self._expected = np.append(self._expected, float(expected_distance))
        self._observations = np.append(self._observations, 1.0)
        self._stimulus = np.append(self._stimulus, self._selfex.initial_stimulus)
        self._concentration = np.append(self._concentration, eq.squash(self._selfex.initial_stimulus))
        self._pair_count, self._last_delta, self._positive = (
            _pad(a, m, m) for a in (self._pair_count, self._last_delta, self._positive)
        )
        for nb, table in self._edges.items():
            self._edges[nb] = table.resized(m, table.pair_count.shape[1])
        return m - 1

    def _reset_network(self) -> None:
        """Stimuli, concentrations and every counter back to their initial values."""
        m = self.antibody_count
        self._stimulus = np.full(m, float(self._selfex.initial_stimulus))
        self._concentration = eq.squash(self._stimulus)
        # counts are kept as float64 (exact below 2**53): eq. 2(b) then divides without conversions
        self._pair_count = np.zeros((m, m))
        self._last_delta = np.zeros((m, m))
        self._positive = np.zeros((m, m))
        for nb, table in self._edges.items():
            self._edges[nb] = _EdgeCounters.zeros(m, table.pair_count.shape[1])
        self._updated = False

    def _edge(self, neighbour: str) -> _EdgeCounters:
        """The cross-pair counters towards ``neighbour``; a ValueError if it is not a neighbour."""
        if neighbour not in self._edges:
            raise ValueError(f"{self.agent_id}: {neighbour!r} is not a neighbour (neighbours: {list(self.neighbours)})")
        return self._edges[neighbour]

    def _expect(self, step: str) -> None:
        if step != self._next:
            raise RuntimeError(f"{self.agent_id}: {step}() called out of order; {self._next}() comes next")

    def _inbox(self, messages: Sequence[Message], round_: str) -> dict[str, list[Message]]:
        """Groups this interval's messages of one round by sender, refusing any other.

        The receiver is not checked again: :meth:`Mailbox.send` delivered only to it.
        """
        inbox: dict[str, list[Message]] = {nb: [] for nb in self.neighbours}
        for msg in messages:
            if msg.sender not in inbox:
                raise MessageError(f"{self.agent_id}: a message from {msg.sender}, not a neighbour of this node")
            if msg.round != round_ or msg.interval != self._interval:
                raise MessageError(
                    f"{self.agent_id}: expected round {round_!r} of interval {self._interval}, "
                    f"got {msg.round!r} of {msg.interval}"
                )
            inbox[msg.sender].append(msg)
        return inbox


def _quaternion(orientation: ArrayLike) -> NDArray[np.float64]:
    q = np.asarray(orientation, dtype=np.float64)
    # sqrt(q·q) is np.linalg.norm(q); a NaN or infinite component makes the comparison False
    if q.shape != (4,) or not abs(math.sqrt(q @ q) - 1.0) <= _UNIT_NORM_TOLERANCE:
        raise ValueError(f"orientation must be a finite unit quaternion (w, x, y, z), got {q}")
    return q


def _pad(array: NDArray, rows: int, cols: int) -> NDArray:
    """Zero-pads a 2-d array at the bottom and right to (rows, cols); the array itself if it fits."""
    if array.shape == (rows, cols):
        return array
    out = np.zeros((rows, cols), dtype=array.dtype)
    out[: array.shape[0], : array.shape[1]] = array
    return out
