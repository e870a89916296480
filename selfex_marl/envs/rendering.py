"""Rendering of the creature: offscreen RGB frames and MuJoCo's passive viewer.

Kept apart from the environment so that ``creature.py`` only simulates.
"""

from __future__ import annotations

import os
import sys
import warnings

import mujoco
import numpy as np
from numpy.typing import NDArray


def _tracking_camera(model: mujoco.MjModel) -> mujoco.MjvCamera:
    """A camera that follows the centre of mass of the whole chain (subtree of ``unit_0``)."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "unit_0")
    camera.distance = 4.0 + 1.6 * model.nbody ** 0.8
    camera.elevation = -35.0
    camera.azimuth = 120.0
    return camera


class FrameRenderer:
    """Renders HxWx3 uint8 frames from a camera that follows the creature."""

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480) -> None:
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        self._camera = _tracking_camera(model)

    def render(self, data: mujoco.MjData) -> NDArray[np.uint8]:
        """Returns the current frame (a fresh array)."""
        self._renderer.update_scene(data, camera=self._camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        """Frees the OpenGL context."""
        self._renderer.close()


def display_available() -> bool:
    """Returns whether a window can be opened (macOS and Windows always can)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class HumanViewer:
    """MuJoCo's passive viewer; without a display it warns once and does nothing."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._handle = None
        if not display_available():
            warnings.warn("render_mode='human' needs a display (no DISPLAY/WAYLAND_DISPLAY); "
                          "not rendering", RuntimeWarning, stacklevel=3)
            return
        try:
            import mujoco.viewer

            self._handle = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
            self._handle.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            self._handle.cam.trackbodyid = _tracking_camera(model).trackbodyid
        except Exception as exc:  # noqa: BLE001 - any viewer failure must not stop the simulation
            warnings.warn(f"could not open MuJoCo's viewer ({exc}); not rendering", RuntimeWarning, stacklevel=3)

    def sync(self) -> None:
        """Shows the current state, if a window is open."""
        if self._handle is not None and self._handle.is_running():
            self._handle.sync()

    def close(self) -> None:
        """Closes the window, if one is open."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None
