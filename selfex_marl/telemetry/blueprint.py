"""The viewer layout saved inside every recording: the 3D view, the time series, the text log."""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from selfex_marl.telemetry import entities


def build_blueprint(agents: Sequence[str], immune: bool = True) -> rrb.Blueprint:
    """Returns the layout: the creature and the event log on the left, the measures on the right.

    Args:
        agents: the unit ids, in chain order (one immune tab each).
        immune: whether the run has immune state to show (SelfEx); pattern runs have none.
    """
    measures: list[rrb.View | rrb.Container] = [
        rrb.TimeSeriesView(name="EnC_tot per interval", origin=entities.ENERGY_TOTAL),
        rrb.TimeSeriesView(name="avgΔS per interval", origin=entities.AVG_DELTA_S),
        rrb.Tabs(
            rrb.TimeSeriesView(name="energy per unit (per phase)", origin=entities.UNIT_ENERGY),
            rrb.TimeSeriesView(name="ΔS per unit", origin=entities.UNIT_DELTA_S),
            rrb.TimeSeriesView(name="wall contacts", origin=entities.WALL_CONTACTS),
            rrb.TextDocumentView(name="config", origin=entities.CONFIG),
        ),
    ]
    if immune:
        measures.append(rrb.Tabs(*(
            rrb.Vertical(
                rrb.TimeSeriesView(name=f"{agent} concentrations", origin=entities.concentration(agent)),
                rrb.TimeSeriesView(name=f"{agent} selected antibody (green +, red - feedback)",
                                   origin=entities.selected(agent)),
                name=agent, row_shares=[2, 1],
            ) for agent in agents
        ), name="immune state"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="creature", origin=entities.WORLD),
                rrb.TextLogView(name="events", origin=entities.EVENTS),
                row_shares=[3, 1],
            ),
            rrb.Vertical(*measures, row_shares=[1, 1, 1, 2][:len(measures)]),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )
