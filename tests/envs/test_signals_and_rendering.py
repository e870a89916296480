"""What a user sees when things go wrong around the env: a signal in a long phase, rendering
on a machine without a display. Each runs in a subprocess, the way a user would meet it
(MuJoCo's OpenGL state and a blocked C call cannot be undone inside the test process)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

LONG_PHASE = """
import signal, sys
import numpy as np
from selfex_marl.envs import creature_v0
if "--sigterm-handler" in sys.argv:  # what a program that cleans up on SIGTERM installs
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
env = creature_v0.parallel_env(n_units=3, t_eval=3600.0, timestep=1e-4)  # one phase: 1.8e7 physics steps, minutes
env.reset(seed=0)
print("stepping", flush=True)
try:
    env.step({a: np.zeros(3) for a in env.agents})
except KeyboardInterrupt:
    try:
        env.step({a: np.zeros(3) for a in env.agents})
    except RuntimeError as exc:
        print("after the interrupt:", exc, flush=True)
    sys.exit(130)
"""


def interrupt_a_long_phase(sig, *args):
    """Starts a step of a very long phase, sends ``sig``; returns (exit code, seconds to exit, stdout)."""
    child = subprocess.Popen([sys.executable, "-c", LONG_PHASE, *args], stdout=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # a background shell may ignore SIGINT
    try:
        assert child.stdout.readline() == "stepping\n"
        time.sleep(0.5)  # inside the phase's physics
        child.send_signal(sig)
        sent = time.monotonic()
        out, _ = child.communicate(timeout=30)
        return child.returncode, time.monotonic() - sent, out
    finally:
        child.kill()
        child.wait()


def test_ctrl_c_in_a_long_phase_is_handled_within_a_second_and_ends_the_episode():
    code, seconds, out = interrupt_a_long_phase(signal.SIGINT)
    assert code == 130, out
    assert seconds < 5.0  # well within a second on a quiet machine; the margin is for a loaded one
    assert "after the interrupt: step() called on a finished episode; call reset() first" in out


def test_a_sigterm_handler_runs_within_a_second_in_a_long_phase():
    code, seconds, _ = interrupt_a_long_phase(signal.SIGTERM, "--sigterm-handler")
    assert code == 143 and seconds < 5.0


RENDER_TWICE = """
import numpy as np
from selfex_marl.envs import creature_v0
from selfex_marl.envs.rendering import RenderingError
env = creature_v0.parallel_env(n_units=3, render_mode="rgb_array")
env.reset(seed=0)
for _ in range(2):
    try:
        frame = env.render()
        print("frame", frame.shape, int(frame.std() > 10), flush=True)
    except RenderingError as exc:
        print("RenderingError", exc, flush=True)
env.close()
"""


def render_twice(**environ):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY",
                                                          "WAYLAND_DISPLAY")}
    run = subprocess.run([sys.executable, "-c", RENDER_TWICE], env={**env, **environ},
                         capture_output=True, text=True, timeout=120)
    return run.returncode, run.stdout.splitlines()


def test_rgb_array_without_mujoco_gl_on_a_headless_machine_picks_a_headless_backend():
    code, lines = render_twice()
    assert code == 0, lines  # never an abort (exit 134)
    assert lines == ["frame (480, 640, 3) 1"] * 2


def test_a_backend_that_cannot_work_gives_the_same_clear_error_every_time():
    code, lines = render_twice(MUJOCO_GL="glfw")  # GLFW without a display
    assert code == 0, lines
    assert len(lines) == 2 and lines[0] == lines[1]
    assert lines[0].startswith("RenderingError MUJOCO_GL=glfw needs a display")
    assert "MUJOCO_GL=egl" in lines[0]


def test_mujoco_gl_when_set_is_honoured():
    assert render_twice(MUJOCO_GL="egl") == (0, ["frame (480, 640, 3) 1"] * 2)


@pytest.mark.parametrize("sig,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_selfex_run_within_a_second_in_a_long_phase(sig, status):
    """Through the CLI and its asyncio runner, which would defer Ctrl-C to the phase's end."""
    psutil = pytest.importorskip("psutil")
    command = [sys.executable, "-m", "selfex_marl.cli", "--physics", "t_eval=3600", "--physics", "timestep=0.0001", "run",
               "--controller", "Type1", "--intervals", "1"]
    child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # a background shell may ignore SIGINT
    try:
        process = psutil.Process(child.pid)
        deadline = time.monotonic() + 60
        while process.cpu_times().user < 4.0 and time.monotonic() < deadline:  # imports, then physics
            time.sleep(0.2)
        child.send_signal(sig)
        sent = time.monotonic()
        _, err = child.communicate(timeout=30)
        assert time.monotonic() - sent < 5.0
        assert child.returncode == status and ("interrupted" in err or "terminated" in err), err
    finally:
        child.kill()
        child.wait()
