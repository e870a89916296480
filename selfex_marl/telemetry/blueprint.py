"""The viewer layout saved inside every recording, sized for a 1600x1000 window.

Left: the 3D view, whose camera follows the creature's middle cube, over a tab group
(the event log, the per-unit measures, wall contacts, the config). Right: EnC_tot and
avgΔS side by side, then, for SelfEx, the immune state of all units as one heat map and
one tab per unit with a bar chart of its concentrations and the antibody it selected;
for a pattern, ΔS and energy per unit.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature_model import unit_name
from selfex_marl.telemetry import entities

CAMERA_OFFSET = (0.35, -0.8, 0.55)
"""Where the camera sits, in creature lengths, from the centre of mass it follows (south, a little east, above)."""


def creature_view(length: float) -> rrb.Spatial3DView:
    """The 3D view: its camera follows the creature's centre of mass, far enough back to frame the whole chain.

    The centre of mass is logged as a frame that only translates, so the camera follows
    the creature as a whole rather than one cube that may roll or tip.

    Args:
        length: the chain's length (m), which sets the camera's distance.
    """
    return rrb.Spatial3DView(
        name="creature (the camera follows it)",
        origin=entities.WORLD,
        eye_controls=rrb.EyeControls3D(
            position=[length * c for c in CAMERA_OFFSET], look_target=[0.0, 0.0, 0.0],
            tracking_entity=entities.CENTRE_OF_MASS,
        ),
    )


def immune_views(agents: Sequence[str]) -> list[rrb.View | rrb.Container]:
    """The immune state: every unit at once as a heat map, then one tab per unit."""
    heat_map = rrb.TensorView(
        name="concentrations: unit × antibody", origin=entities.IMMUNE_HEAT_MAP,
        scalar_mapping=rrb.TensorScalarMapping(colormap="viridis"), view_fit="fill",
    )
    per_unit = rrb.Tabs(*(
        rrb.Vertical(
            rrb.BarChartView(name=f"{agent} concentrations", origin=entities.concentration(agent),
                             plot_legend=rrb.PlotLegend(visible=False)),
            rrb.TimeSeriesView(name=f"{agent} selected antibody (green +, red −)",
                               origin=entities.selected(agent), plot_legend=rrb.PlotLegend(visible=False)),
            name=agent, row_shares=[3, 2],
        ) for agent in agents
    ), name="each unit")
    return [heat_map, per_unit]


def build_blueprint(agents: Sequence[str], length: float, immune: bool = True,
                    play_state: str = "paused") -> rrb.Blueprint:
    """Returns the layout of a recording.

    Args:
        agents: the unit ids, in chain order (one immune tab each).
        length: the chain's length (m), for the camera's distance.
        immune: whether the run has immune state to show (SelfEx); pattern runs have none.
        play_state: the time cursor when the file opens: ``"paused"`` at the start,
            ``"following"`` at the end (the screenshots use it).
    """
    measures = rrb.Horizontal(
        rrb.TimeSeriesView(name="EnC_tot per interval", origin=entities.ENERGY_TOTAL,
                           plot_legend=rrb.PlotLegend(visible=False)),
        rrb.TimeSeriesView(name="avgΔS per interval", origin=entities.AVG_DELTA_S,
                           plot_legend=rrb.PlotLegend(visible=False)),
    )
    unit_energy = rrb.TimeSeriesView(name="energy per unit (per phase)", origin=entities.UNIT_ENERGY)
    unit_delta_s = rrb.TimeSeriesView(name="ΔS per unit", origin=entities.UNIT_DELTA_S)
    right: list[rrb.View | rrb.Container] = [measures, *immune_views(agents)] if immune else [
        measures, unit_delta_s, unit_energy]
    details = [rrb.TextLogView(name="events", origin=entities.EVENTS), *([unit_energy, unit_delta_s] if immune else []),
               rrb.TimeSeriesView(name="wall contacts", origin=entities.WALL_CONTACTS),
               rrb.TextDocumentView(name="config", origin=entities.CONFIG)]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(creature_view(length), rrb.Tabs(*details, name="details"), row_shares=[5, 2]),
            rrb.Vertical(*right, row_shares=[2, 2, 3]),
            column_shares=[1, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=entities.SIM_TIME, play_state=play_state),
    )


def recording_blueprint(config: CreatureConfig, controller: str, play_state: str = "paused") -> rrb.Blueprint:
    """The layout :class:`~selfex_marl.telemetry.RunRecorder` saves for a run of ``controller`` on ``config``.

    Args:
        config: the creature (its units and the chain's length).
        controller: ``"selfex"`` (immune views) or a pattern name.
        play_state: see :func:`build_blueprint`.
    """
    agents = [unit_name(i) for i in range(config.n_units)]
    return build_blueprint(agents, config.n_units * (config.cube_edge + config.gap), immune=controller == "selfex",
                           play_state=play_state)
