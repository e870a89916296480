"""Rendering of the creature: offscreen RGB frames and MuJoCo's passive viewer, and the
camera's framing, which the Bullet engine's frames share.

Kept apart from the environment so that ``creature.py`` only simulates.
"""

from __future__ import annotations

import ctypes.util
import importlib
import os
import sys
import time
import warnings

import mujoco
import numpy as np
from numpy.typing import NDArray


class ChainCamera:
    """The one framing of both render modes: aimed at the mean of the cubes' centres.

    A free camera whose ``lookat`` follows the chain, from a distance that grows with its
    length; the same for ``rgb_array`` frames and the ``human`` viewer's opening view.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self._body_ids = _unit_body_ids(model)
        self.camera = mujoco.MjvCamera()
        set_framing(self.camera, len(self._body_ids))

    def aim(self, camera: mujoco.MjvCamera, data: mujoco.MjData) -> None:
        """Points ``camera`` at the chain's current centre (``data.xpos`` must be current)."""
        camera.lookat[:] = data.xpos[self._body_ids].mean(axis=0)


CAMERA_ELEVATION = -35.0
"""The camera looks down at this angle (degrees)."""
CAMERA_AZIMUTH = 120.0
"""... along this direction about the vertical (degrees from +x)."""


def chain_camera_distance(n_units: int) -> float:
    """The camera's distance from the chain's centre: it grows with the chain's length."""
    return 4.0 + 1.6 * (n_units + 1) ** 0.8


def camera_eye(lookat: NDArray[np.float64], distance: float) -> NDArray[np.float64]:
    """Where a MuJoCo free camera aimed at ``lookat`` from ``distance`` at the framing's angles sits."""
    elevation, azimuth = np.radians(CAMERA_ELEVATION), np.radians(CAMERA_AZIMUTH)
    forward = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return np.asarray(lookat, dtype=np.float64) - distance * forward


def set_framing(camera: mujoco.MjvCamera, n_units: int) -> None:
    """Sets a free camera's distance and angles for a chain of ``n_units`` cubes."""
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance = chain_camera_distance(n_units)
    camera.elevation = CAMERA_ELEVATION
    camera.azimuth = CAMERA_AZIMUTH


def _unit_body_ids(model: mujoco.MjModel) -> list[int]:
    """Ids of the bodies ``unit_0``, ``unit_1``, ... (the cubes), in chain order."""
    ids = []
    while (body := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"unit_{len(ids)}")) >= 0:
        ids.append(body)
    return ids


class RenderingError(RuntimeError):
    """No OpenGL context could be made for ``rgb_array`` frames; the message says what to do."""


_HEADLESS_BACKENDS = (("egl", "EGL"), ("osmesa", "OSMesa"))
"""MuJoCo's headless OpenGL backends, in the order tried, with the library each needs."""
_context_failure: RenderingError | None = None
"""The first failure to make a context: later tries raise it again instead of touching OpenGL."""


def _gl_context_class() -> type | None:
    """Returns the OpenGL context class for offscreen frames.

    ``MUJOCO_GL``, when set, decides (MuJoCo's own choice at its import). Unset, a machine
    with a display uses MuJoCo's default (GLFW); a headless one uses EGL, else OSMesa,
    whichever library is installed.

    Raises:
        RenderingError: GLFW without a display, or no headless backend installed.
    """
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if requested in ("disable", "disabled", "off", "false", "0"):
        return None  # the caller has made an OpenGL context current itself
    if requested not in ("", "glfw", "enable", "enabled", "on", "true", "1") or display_available():
        return importlib.import_module("mujoco.gl_context").GLContext  # MuJoCo's choice
    if requested:
        raise RenderingError(f"MUJOCO_GL={requested} needs a display (no DISPLAY/WAYLAND_DISPLAY); "
                             "use MUJOCO_GL=egl or MUJOCO_GL=osmesa on a headless machine")
    for backend, library in _HEADLESS_BACKENDS:
        if ctypes.util.find_library(library):
            module = importlib.import_module(f"mujoco.{backend}")
            return module.GLContext
    raise RenderingError("no display and no headless OpenGL library (EGL or OSMesa): install one "
                         "(Debian: libegl1 or libosmesa6) or set MUJOCO_GL")


def _new_gl_context(width: int, height: int):
    """Makes and binds an OpenGL context, or raises the same :class:`RenderingError` every time."""
    global _context_failure
    if _context_failure is not None:
        raise _context_failure
    try:
        context_class = _gl_context_class()
        context = context_class(width, height) if context_class is not None else None
        if context is not None:
            context.make_current()
    except Exception as exc:  # noqa: BLE001 - a second try after a failure can abort Python
        _context_failure = exc if isinstance(exc, RenderingError) else RenderingError(
            f"could not make an OpenGL context for rgb_array frames ({type(exc).__name__}: {exc}); "
            "on a headless machine set MUJOCO_GL=egl or MUJOCO_GL=osmesa")
        raise _context_failure from None
    return context


class FrameRenderer:
    """Renders HxWx3 uint8 frames from a camera that follows the creature.

    It makes its OpenGL context itself (``mujoco.Renderer`` takes the one ``MUJOCO_GL``
    named when MuJoCo was imported), so that a headless machine without ``MUJOCO_GL``
    still renders: see :func:`_gl_context_class`.

    Raises:
        RenderingError: no OpenGL context can be made (the same error every time).
    """

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480) -> None:
        self._model = model
        self._context = _new_gl_context(width, height)
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), np.uint8)
        self._framing = ChainCamera(model)

    def render(self, data: mujoco.MjData) -> NDArray[np.uint8]:
        """Returns the current frame (a fresh array)."""
        if self._context is not None:
            self._context.make_current()
        self._framing.aim(self._framing.camera, data)
        mujoco.mjv_updateScene(self._model, data, self._option, None, self._framing.camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._mjr)
        return np.flipud(self._pixels).copy()  # OpenGL's rows run bottom-up

    def close(self) -> None:
        """Frees the OpenGL context."""
        if self._context is not None:
            self._context.make_current()
        self._mjr.free()
        if self._context is not None:
            self._context.free()
            self._context = None


def display_available() -> bool:
    """Returns whether a window can be opened (macOS and Windows always can)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class HumanViewer:
    """MuJoCo's passive viewer, framed like ``rgb_array`` frames (:class:`ChainCamera`).

    Its camera follows the chain; the user can still turn and zoom it. It shows at most
    ``fps`` frames per second, so that one frame per step plays at simulated speed.
    Without a display it warns once and does nothing.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, fps: float) -> None:
        self._handle = None
        self._data = data
        self._period = 1.0 / fps
        self._last_sync: float | None = None
        self._framing = ChainCamera(model)
        if not display_available():
            warnings.warn("render_mode='human' needs a display (no DISPLAY/WAYLAND_DISPLAY); "
                          "not rendering", RuntimeWarning, stacklevel=3)
            return
        try:
            import mujoco.viewer

            self._handle = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
            with self._handle.lock():
                set_framing(self._handle.cam, len(_unit_body_ids(model)))
        except Exception as exc:  # noqa: BLE001 - any viewer failure must not stop the simulation
            warnings.warn(f"could not open MuJoCo's viewer ({exc}); not rendering", RuntimeWarning, stacklevel=3)

    def sync(self) -> None:
        """Shows the current state, if a window is open, no sooner than a frame period after the last."""
        if self._handle is not None and self._handle.is_running():
            if self._last_sync is not None:
                time.sleep(max(0.0, self._last_sync + self._period - time.monotonic()))
            with self._handle.lock():
                self._framing.aim(self._handle.cam, self._data)
            self._handle.sync()
            self._last_sync = time.monotonic()

    def close(self) -> None:
        """Closes the window, if one is open."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None
