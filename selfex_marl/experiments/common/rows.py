"""The rows of ``selfex reproduce``'s Table 2 and the runs that fill them.

A row is a pattern, SelfEx (its paper constants, the best searched ones, an ablation),
the best fixed mix found of Table 1's pieces, or another controller; :func:`plan_runs` turns
the rows into :class:`~selfex_marl.experiments.common.run_store.RunSpec` s on the same starts ×
seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.config import CreatureConfig
from selfex_marl.experiments.common.run_store import LONG, TABLE, RunSpec, controller_code
from selfex_marl.patterns import PATTERN_NAMES
from selfex_marl.runtime.registry import BUILTIN, resolve_controller


@dataclass(frozen=True)
class Row:
    """One row of the comparison: a pattern, SelfEx, or a SelfEx ablation."""

    label: str
    """Short id, used in file names and the CSV."""
    title: str
    """What the Markdown table shows."""
    controller: str
    """``"selfex"``, a pattern name, or another controller's name (an extra row)."""
    selfex_changes: tuple[tuple[str, object], ...] = ()
    """SelfExConfig fields changed from the base configuration (ablations)."""

    def selfex_config(self, base: SelfExConfig) -> SelfExConfig | None:
        """The SelfEx constants of this row, or None for a pattern."""
        if not resolve_controller(self.controller).takes("selfex"):
            return None
        return replace(base, **dict(self.selfex_changes))


PATTERN_ROWS = tuple(Row(name, name, name) for name in PATTERN_NAMES)
SELFEX_ROW = Row("SelfEx", "SelfEx", "selfex")
BEST_ROW = Row("SelfEx-best", "SelfEx, best searched configuration", "selfex")
"""SelfEx with the constants of a ``best.json`` of ``selfex search`` (``selfex reproduce --best FILE``)."""
ABLATION_ROWS = (
    Row("SelfEx-internal", "SelfEx, internal network only (K_ext = 0)", "selfex", (("k_ext", 0.0),)),
    Row("SelfEx-external", "SelfEx, external network only (K_int = 0)", "selfex", (("k_int", 0.0),)),
    Row("SelfEx-no-mutation", "SelfEx without α/β mutation", "selfex", (("mutation", False),)),
)
FIXED_MIX_ROW = Row("fixed-mix", "best fixed mix found (offline search)", "open-loop")
"""The open-loop mix of Table 1 columns found by ``selfex fixed-mix`` (CMA-ES, EnC_tot <= 10, over
starts apart from the rows' seeds), played from every start: the best mix that search found, not a bound."""
ROWS = (*PATTERN_ROWS, SELFEX_ROW, *ABLATION_ROWS)


def extra_rows(controllers: list[str] | tuple[str, ...]) -> tuple[Row, ...]:
    """One row per further controller (``selfex reproduce --controller NAME``), checked now.

    Raises:
        ValueError: an unknown or unloadable controller, a built-in (it has its row), or a
            name given twice.
    """
    for name in controllers:
        if name in BUILTIN:
            raise ValueError(f"--controller {name}: a built-in controller has its own row already")
        resolve_controller(name)
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"--controller given twice: {sorted(n for n in controllers if controllers.count(n) > 1)}")
    return tuple(Row(name.replace(":", "-").replace("/", "-"), name, name) for name in controllers)


def varied(physics: CreatureConfig) -> bool:
    """Whether a seed changes a deterministic controller's run: a jittered start or perturbations."""
    return physics.reset_noise_scale > 0 or physics.perturbation_probability > 0


def plan_runs(
    physics: CreatureConfig, selfex: SelfExConfig, runs: int, intervals: int, long_intervals: int,
    pre_experiment_key: str, code: str = "", extra: tuple[Row, ...] = (),
    best: tuple[SelfExConfig, str] | None = None, mix: np.ndarray | None = None,
) -> list[RunSpec]:
    """Every run of a reproduction, in the order they are reported.

    Every row runs over seeds 0..runs-1, each seed its own start when ``physics`` jitters
    starts (``reset_noise_scale > 0``). Patterns and the fixed mix are deterministic from one
    start without perturbations (the paper's footnote 2), so from the plain start they run
    once (seed 0). ``best``: the best searched SelfEx constants and their pre-experiment
    key (a :data:`BEST_ROW`); ``mix``: the (n, 2, 3) forces of the :data:`FIXED_MIX_ROW`.
    """
    fixed_seeds = range(runs) if varied(physics) else range(1)
    forces = None if mix is None else tuple(tuple(tuple(float(f) for f in phase) for phase in unit) for unit in mix)
    specs: list[RunSpec] = []

    def add(row: Row, seed: int, length: str, base: SelfExConfig = selfex, key: str = pre_experiment_key,
            row_forces: tuple | None = None) -> None:
        row_selfex = row.selfex_config(base)
        specs.append(RunSpec(
            row.label, row.controller, seed, intervals if length == TABLE else long_intervals, length,
            physics, row_selfex, key if row_selfex is not None else None, code,
            forces=row_forces, controller_code=controller_code(row.controller),
        ))

    for row in PATTERN_ROWS:
        for seed in fixed_seeds:
            add(row, seed, TABLE)
    for seed in range(runs):
        add(SELFEX_ROW, seed, TABLE)
    if best is not None:
        for seed in range(runs):
            add(BEST_ROW, seed, TABLE, *best)
    if forces is not None:
        for seed in fixed_seeds:
            add(FIXED_MIX_ROW, seed, TABLE, row_forces=forces)
    for row in (*ABLATION_ROWS, *extra):
        for seed in range(runs):
            add(row, seed, TABLE)
    for row in (SELFEX_ROW, *PATTERN_ROWS):
        add(row, 0, LONG)
    return specs
