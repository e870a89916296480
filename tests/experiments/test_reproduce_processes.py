"""``selfex reproduce`` leaves no process behind, however it is stopped (SIGTERM, SIGKILL)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

ARGS = ("--physics", "n_units=3", "reproduce", "--runs", "1", "--intervals", "3", "--long-intervals", "400",
        "--workers", "2")


def _start(tmp_path) -> tuple[subprocess.Popen, list[psutil.Process]]:
    """Starts a reproduction and waits until both workers run; returns it and its descendants."""
    env = {**os.environ, "SELFEX_CACHE_DIR": str(tmp_path / "cache")}
    process = subprocess.Popen([sys.executable, "-m", "selfex_marl.cli", *ARGS,
                                "--out", str(tmp_path / "out")],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        children = psutil.Process(process.pid).children(recursive=True)
        workers = [c for c in children if "spawn_main" in _command_line(c)]
        if len(workers) >= 2:
            return process, children
        time.sleep(0.1)
    process.kill()
    pytest.fail("the workers did not start")


def _command_line(process: psutil.Process) -> str:
    """Its command line, or "" for one already gone or a zombie (a short-lived child such as ``git``)."""
    try:
        return " ".join(process.cmdline())
    except psutil.Error:
        return ""


def _all_gone(processes: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    _, alive = psutil.wait_procs(processes, timeout=timeout)
    return alive


def test_sigkill_of_the_main_process_takes_its_workers_with_it(tmp_path):
    process, children = _start(tmp_path)
    process.kill()  # no handler runs: only the kernel can stop the workers (parent-death signal)
    process.communicate(timeout=30)
    alive = _all_gone(children, timeout=20)
    for orphan in alive:
        orphan.kill()
    assert alive == [], [p.cmdline() for p in alive]


def test_sigterm_stops_the_workers_and_exits_143(tmp_path):
    process, children = _start(tmp_path)
    process.send_signal(signal.SIGTERM)  # what timeout, Docker and systemd send
    try:
        _, stderr = process.communicate(timeout=60)
    finally:
        alive = _all_gone(children, timeout=20)
        for orphan in alive:  # never leave them to the next test
            orphan.kill()
    assert process.returncode == 143, stderr
    assert "Traceback" not in stderr and "terminated" in stderr, stderr
    assert alive == []
    saved = list((tmp_path / "out" / "runs").glob("*.json"))  # often none yet: each is whole
    assert all(json.loads(p.read_text())["key"] for p in saved)
    assert not list((tmp_path / "out" / "runs").glob(".*.tmp"))
