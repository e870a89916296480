"""scripts/lockcheck.py: what the bootstrap uses to tell whether .venv is the lock's."""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata

import pytest

from tests.conftest import ROOT, _lockcheck



@pytest.fixture(scope="module")
def lockcheck():
    return _lockcheck()


def test_pins_read_every_locked_package(lockcheck):
    pins = lockcheck.pins(ROOT / "requirements" / "test.txt")
    assert pins["mujoco"] == "4.1.0"
    assert {"numpy", "pettingzoo", "rerun-sdk", "pytest", "ray"} <= set(pins)


def test_the_test_lock_covers_the_run_lock_with_the_same_versions(lockcheck):
    assert lockcheck.covers(ROOT / "requirements" / "test.txt", ROOT / "requirements" / "run.txt")
    assert not lockcheck.covers(ROOT / "requirements" / "run.txt", ROOT / "requirements" / "test.txt")


def test_drift_names_a_moved_a_missing_and_an_extra_package(lockcheck, tmp_path):
    numpy = metadata.version("numpy")
    lock = tmp_path / "lock.txt"
    lock.write_text(f"numpy=={numpy} \\\n    --hash=sha256:00\nmujoco==0.0.1\nnot-a-package-xyz==1.0\n")
    lines = lockcheck.drift(lock)
    assert f"mujoco {metadata.version('mujoco')} (lock: 0.0.1)" in lines
    assert "not-a-package-xyz missing (lock: 1.0)" in lines
    assert any(line.startswith("pettingzoo ") and "not in the lock" in line for line in lines)
    assert not any(line.startswith("numpy") for line in lines)
    assert not any("not in the lock" in line for line in lockcheck.drift(lock, exact=False))


def _lockcheck_run(*argv: str) -> subprocess.CompletedProcess:
    """``scripts/lockcheck.py`` in a fresh interpreter, as the bootstrap runs it (other tests may
    have put paths on this process's ``sys.path``)."""
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "lockcheck.py"), *argv], capture_output=True,
                          text=True, timeout=60)


def test_one_call_checks_the_versions_the_lock_asked_for_and_the_checkout(tmp_path):
    test_lock, run_lock = str(ROOT / "requirements" / "test.txt"), str(ROOT / "requirements" / "run.txt")
    done = _lockcheck_run(test_lock, "--covers", run_lock, "--project", str(ROOT))
    assert done.returncode == 0, done.stdout
    done = _lockcheck_run(test_lock, "--covers", run_lock, "--project", str(tmp_path))
    assert done.returncode == 1 and "selfex_marl is not installed from" in done.stdout
    done = _lockcheck_run(run_lock, "--covers", test_lock, "--allow-extra")
    assert done.returncode == 1 and "run.txt does not hold every pin of test.txt" in done.stdout
