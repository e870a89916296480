"""Entity paths and timeline names of a recording (``docs/telemetry.md`` describes each).

Names only, no rerun import: tests and tools can read a recording by these names.
"""

from __future__ import annotations

APPLICATION_ID = "selfex_marl"
"""Application id of every recording the recorder writes."""

SIM_TIME = "sim_time"
"""Duration timeline: MuJoCo's ``data.time`` (s)."""
PHASE = "phase"
"""Sequence timeline: clock phases simulated so far (0 at reset, k + 1 after the k-th step);
``sim_time == phase * t_eval / 2``."""
INTERVAL = "interval"
"""Sequence timeline: the interval a row belongs to (0 at reset and in the first interval)."""

WORLD = "/world"
ARENA = "/world/arena"
UNITS = "/world/units"
CENTRE_OF_MASS = "/world/centre_of_mass"
TRAJECTORY = "/world/trajectory"
MESSAGES = "/world/messages"
MESSAGE_RECORD = "message"
"""Component of ``MESSAGES``, beside the arrows: each message's ``to_dict()`` as JSON, in arrow order."""
PERTURBATION_ARROWS = "/world/perturbations"

CONFIG = "/config"

METRICS = "/metrics"
ENERGY_TOTAL = f"{METRICS}/energy_total"
AVG_DELTA_S = f"{METRICS}/avg_delta_s"
UNIT_ENERGY = f"{METRICS}/unit_energy"
UNIT_DELTA_S = f"{METRICS}/unit_delta_s"
WALL_CONTACTS = f"{METRICS}/wall_contacts"

IMMUNE = "/immune"
IMMUNE_HEAT_MAP = f"{IMMUNE}/concentrations"
"""Every unit's concentrations as one tensor per interval: row = unit, column = antibody id."""
IMMUNE_COLOUR_SCALE = f"{IMMUNE}/colour_scale"
"""The heat map's colour scale: a static tensor of 101 concentrations, 0 to 1."""
HEAT_MAP_COLORMAP = "viridis"
"""Colormap of the heat map and its scale; both map concentration 0 -> 1 over the whole range."""

EVENTS = "/events"
MUTATIONS = "/events/mutations"
PERTURBATIONS = "/events/perturbations"
WALL_CONTACT_EVENTS = "/events/wall_contacts"
RUN_EVENTS = "/events/run"
FAULTS = "/events/faults"


def arena_geom(name: str) -> str:
    """Entity of an arena geom (``floor``, ``wall_east``, ...), named as in MuJoCo."""
    return f"{ARENA}/{name}"


def unit(agent: str) -> str:
    """Entity of one cube: its box, moved by its pose (``/world/units/unit_3``)."""
    return f"{UNITS}/{agent}"


def concentration(agent: str) -> str:
    """Entity of a unit's antibody concentrations: a bar chart, one bar per antibody id."""
    return f"{IMMUNE}/{agent}/concentration"


def selected(agent: str) -> str:
    """Entity of a unit's selected antibody (its id), coloured by the feedback sign."""
    return f"{IMMUNE}/{agent}/selected"


def feedback(agent: str) -> str:
    """Entity of the feedback sign (+1/-1) of the antibody a unit tested in the interval."""
    return f"{IMMUNE}/{agent}/feedback"
PROVENANCE = "provenance"
"""The recording property (``/__properties/provenance``) saying what made the file (:mod:`selfex_marl.provenance`)."""
