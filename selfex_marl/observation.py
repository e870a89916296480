"""The layout of an agent's observation, shared by the environment and the agents.

Kept free of MuJoCo so that ``agents/`` can read observations without importing physics.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

OBS_SIZE = 14
"""Entries of a cube's own observation: all of it unless it observes neighbours."""
ORIENTATION = slice(0, 4)
"""Quaternion (w, x, y, z), world frame."""
POSITION = slice(4, 7)
LINEAR_VELOCITY = slice(7, 10)
ANGULAR_VELOCITY = slice(10, 13)
CLOCK_INDEX = 13
"""+1: the coming step is phase P; -1: phase N."""
LINEAR_VELOCITY_LIMIT = 10.0
"""Bound of each linear velocity component, in cube edges per second (observations are
clipped to it). The calibrated creature moves at under 1 edge/s; a fall from 5 edges
reaches about 10."""
ANGULAR_VELOCITY_LIMIT = 20.0
"""Bound of each angular velocity component, rad/s (observations are clipped to it)."""
NEIGHBOUR_SIZE = 8
"""Entries per neighbour slot, after the cube's own (``observe_neighbours > 0``)."""
NEIGHBOUR_POSITION = slice(0, 3)
"""In a slot: the neighbour's centre relative to the cube's, in the cube's frame (MuJoCo's
body axes: x along the chain at rest, z up at rest)."""
NEIGHBOUR_ORIENTATION = slice(3, 7)
"""In a slot: the neighbour's orientation in the cube's frame, ``conj(q_cube) * q_neighbour``
(w, x, y, z), the sign with ``w >= 0``."""
NEIGHBOUR_PRESENT = 7
"""In a slot: 1 if the neighbour exists, 0 past the chain's end (then the slot is all 0)."""
PHASES = ("P", "N")
CLOCK_VALUES = (1.0, -1.0)


def phase_of(observation: NDArray[np.float64]) -> int:
    """Returns 0 (phase P) or 1 (phase N) from the clock in an observation."""
    return 0 if observation[CLOCK_INDEX] > 0 else 1


def observation_size(observe_neighbours: int, message_width: int = 0) -> int:
    """Length of an observation of a cube that observes ``observe_neighbours`` hops either
    side and hears ``message_width`` floats from each neighbour."""
    return OBS_SIZE + 2 * observe_neighbours * NEIGHBOUR_SIZE + 2 * message_width


FORCE = slice(0, 3)
"""In an action: the force at the cube's centre, in its own frame."""


def action_size(message_width: int) -> int:
    """Length of an action: the force, then ``message_width`` floats to each neighbour."""
    return FORCE.stop + 2 * message_width


def sent_slot(side: int, message_width: int) -> slice:
    """In an action: the message to the neighbour towards ``unit_0`` (``side`` -1) or to the
    other one (``side`` +1)."""
    start = FORCE.stop + (side > 0) * message_width
    return slice(start, start + message_width)


def received_slot(side: int, observe_neighbours: int, message_width: int) -> slice:
    """In an observation: the message last heard from the neighbour towards ``unit_0``
    (``side`` -1) or from the other one (``side`` +1), after the neighbour slots."""
    start = observation_size(observe_neighbours) + (side > 0) * message_width
    return slice(start, start + message_width)


def with_silence(force: NDArray, message_width: int) -> NDArray:
    """An action of ``force`` that says nothing on the environment's channel (zeros after
    it, in its dtype); ``force`` itself without a channel."""
    if not message_width:
        return force
    force = np.asarray(force)
    return np.concatenate([force, np.zeros(2 * message_width, dtype=force.dtype)])


def neighbour_slot(hop: int, side: int) -> slice:
    """The slot of the neighbour ``hop`` cubes away (1, 2, ...) towards ``unit_0`` (``side`` -1)
    or towards the other end (``side`` +1): slots go hop by hop, -1 before +1."""
    start = OBS_SIZE + (2 * (hop - 1) + (side > 0)) * NEIGHBOUR_SIZE
    return slice(start, start + NEIGHBOUR_SIZE)
