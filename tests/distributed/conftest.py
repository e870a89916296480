"""Fixtures of the tcp tests: a tiny pre-experiment, and a check that no process is left behind."""

from __future__ import annotations

import subprocess
import sys
import time

import psutil
import pytest

from selfex_marl.config import CreatureConfig

N_UNITS = 4
PHYSICS = CreatureConfig(n_units=N_UNITS, max_intervals=5)


@pytest.fixture(scope="session")
def pre(small_pre_experiment):
    """The pre-experiment of :data:`PHYSICS`'s 4 units (the shared one of ``tests/conftest.py``)."""
    return small_pre_experiment


def live_children() -> list[psutil.Process]:
    """This process's descendants that are still running (not zombies)."""
    alive = []
    for child in psutil.Process().children(recursive=True):
        try:
            if child.status() != psutil.STATUS_ZOMBIE:
                alive.append(child)
        except psutil.NoSuchProcess:
            pass
    return alive


@pytest.fixture
def startup_window() -> float:
    """Seconds in which the real agent processes of a start-up test can connect on this machine, now.

    Three times what ``N_UNITS - 1`` processes importing the agent's module in parallel take
    (the bulk of an agent's start), at least 1.5 s: a test whose other agents must connect
    within a window gets one scaled to the load, and still fails if the start is unbounded.
    """
    start = time.monotonic()
    importing = [subprocess.Popen([sys.executable, "-c", "import selfex_marl.distributed.agent_process"])
                 for _ in range(N_UNITS - 1)]
    for process in importing:
        process.wait(timeout=120)
    return max(1.5, 3 * (time.monotonic() - start))


@pytest.fixture(autouse=True)
def no_process_left_behind():
    """Fails a test that leaves a child process running (or a zombie nobody reaped)."""
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    yield
    deadline = time.monotonic() + 2.0
    while (left := [p for p in psutil.Process().children(recursive=True) if p.pid not in before]) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, f"processes left behind: {[describe(p) for p in left]}"


def describe(process: psutil.Process) -> str:
    try:
        return f"{process.pid} {process.status()} {' '.join(process.cmdline()[-6:])}"
    except psutil.Error:
        return f"{process.pid} (gone or a zombie)"
