"""The viewer layout saved inside every recording, sized for a 1600x1000 window.

Left: the 3D view, whose camera follows the creature's centre of mass, over a tab group
(the event log, the per-unit measures, wall contacts, the CreatureConfig). Right: EnC_tot and
avgΔS side by side, then, for SelfEx, the immune state of all units as one heat map
(with its colour scale) and one tab per unit with a bar chart of its concentrations and
the antibody it selected; for a pattern, ΔS and energy per unit. The time cursor follows
the data, so a file opens on the end of the run.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun as rr
import rerun.blueprint as rrb

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature_model import unit_name
from selfex_marl.telemetry import entities

CAMERA_OFFSET = (0.35, -0.8, 0.55)
LEGEND_ROOM = 0.3
"""Per-unit plots show this fraction of the run's length past its end: their legends sit there, off the lines."""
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


def time_axis(duration: float | None, room: float = 0.0) -> rrb.TimeAxis | None:
    """The x axis of a plot: the whole run (``duration``, s) and ``room`` times as much past its end.

    Without it the viewer, its cursor following the data, would show only the run's last stretch.
    """
    if duration is None:
        return None
    return rrb.TimeAxis(view_range=rr.TimeRange(start=rr.TimeRangeBoundary.absolute(seconds=0.0),
                                                end=rr.TimeRangeBoundary.absolute(seconds=duration * (1.0 + room))))


def plot(name: str, origin: str, duration: float | None, legend: bool = False) -> rrb.TimeSeriesView:
    """A plot over the whole run; a ``legend`` sits in the top right, past the run's end, off the lines."""
    return rrb.TimeSeriesView(
        name=name, origin=origin, axis_x=time_axis(duration, LEGEND_ROOM if legend else 0.0),
        plot_legend=rrb.PlotLegend("RightTop") if legend else rrb.PlotLegend(visible=False),
    )


def immune_views(agents: Sequence[str], duration: float | None) -> list[rrb.View | rrb.Container]:
    """The immune state: every unit at once as a heat map over its colour scale, then one tab per unit."""
    mapping = rrb.TensorScalarMapping(colormap=entities.HEAT_MAP_COLORMAP)
    heat_map = rrb.Vertical(
        rrb.TensorView(name=f"concentration: rows {agents[0]} (top) … {agents[-1]}, columns antibody id",
                       origin=entities.IMMUNE_HEAT_MAP, scalar_mapping=mapping, view_fit="fill",
                       slice_selection=rrb.TensorSliceSelection(width=1, height=0)),
        rrb.TensorView(name="colour scale: concentration 0 (left) → 1 (right)", origin=entities.IMMUNE_COLOUR_SCALE,
                       scalar_mapping=mapping, view_fit="fill", slice_selection=rrb.TensorSliceSelection(width=0)),
        row_shares=[4, 1],
    )
    per_unit = rrb.Tabs(*(
        rrb.Vertical(
            rrb.BarChartView(name=f"{agent} concentrations", origin=entities.concentration(agent),
                             plot_legend=rrb.PlotLegend(visible=False)),
            plot(f"{agent} selected antibody (green +, red −)", entities.selected(agent), duration),
            name=agent, row_shares=[3, 2],
        ) for agent in agents
    ), name="each unit")
    return [heat_map, per_unit]


def build_blueprint(agents: Sequence[str], length: float, immune: bool = True,
                    duration: float | None = None) -> rrb.Blueprint:
    """Returns the layout of a recording.

    Args:
        agents: the unit ids, in chain order (one immune tab each).
        length: the chain's length (m), for the camera's distance.
        immune: whether the run has immune state to show (SelfEx); pattern runs have none.
        duration: the run's planned length (s of simulated time), which leaves room for the
            per-unit plots' legends past its end; None lets the viewer fit the data.
    """
    measures = rrb.Horizontal(plot("EnC_tot", entities.ENERGY_TOTAL, duration),
                              plot("avgΔS", entities.AVG_DELTA_S, duration))
    unit_energy = plot("energy per unit (per phase)", entities.UNIT_ENERGY, duration, legend=True)
    unit_delta_s = plot("ΔS per unit", entities.UNIT_DELTA_S, duration, legend=True)
    right: list[rrb.View | rrb.Container] = [measures, *immune_views(agents, duration)] if immune else [
        measures, unit_delta_s, unit_energy]
    details = [rrb.TextLogView(name="events", origin=entities.EVENTS), *([unit_energy, unit_delta_s] if immune else []),
               plot("wall contacts", entities.WALL_CONTACTS, duration),
               rrb.TextDocumentView(name="config", origin=entities.CONFIG)]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(creature_view(length), rrb.Tabs(*details, name="details"), row_shares=[5, 2]),
            rrb.Vertical(*right, row_shares=[2, 3, 3]),
            column_shares=[1, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # "following": the cursor stays at the newest data, i.e. the run's end once the file is loaded
        rrb.TimePanel(state="collapsed", timeline=entities.SIM_TIME, play_state="following"),
    )


def recording_blueprint(physics: CreatureConfig, immune: bool) -> rrb.Blueprint:
    """The layout :class:`~selfex_marl.telemetry.RunRecorder` saves for a run on ``physics``.

    Args:
        physics: the creature (its units, the chain's length, ``max_intervals × t_eval`` the run's length).
        immune: whether the controller's agents report immune state (its ``telemetry`` names
            :data:`~selfex_marl.agents.controller.IMMUNE_STATE`): the immune views.
    """
    agents = [unit_name(i) for i in range(physics.n_units)]
    return build_blueprint(agents, physics.n_units * (physics.cube_edge + physics.gap), immune=immune,
                           duration=physics.max_intervals * physics.t_eval)
