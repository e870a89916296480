"""Shared test settings (headless rendering), the report's versions line, and the one small
pre-experiment tests share."""

import importlib.util
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from selfex_marl import provenance as provenance_module  # noqa: E402 - after MUJOCO_GL is set
from selfex_marl.config import CreatureConfig  # noqa: E402
from selfex_marl.runtime.pre_experiment import (  # noqa: E402
    PreExperimentConfig,
    run_pre_experiment,
)

SMALL_CREATURE_UNITS = 4
ROOT = Path(__file__).resolve().parent.parent
TEST_LOCK = ROOT / "requirements" / "test.txt"


def _lockcheck():
    spec = importlib.util.spec_from_file_location("lockcheck", ROOT / "scripts" / "lockcheck.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def pytest_report_header(config):
    """Says at the top of the report whether the installed versions are the lock's: a golden or
    results test failing under other versions is read for what it is."""
    differences = _lockcheck().drift(TEST_LOCK)
    if not differences:
        return f"versions: as locked ({TEST_LOCK.relative_to(ROOT)})"
    shown = "; ".join(differences[:8]) + ("; ..." if len(differences) > 8 else "")
    return [f"WARNING: NOT THE LOCKED VERSIONS ({len(differences)} differ from {TEST_LOCK.relative_to(ROOT)}): "
            f"{shown}", "golden and results tests may fail for that reason alone; scripts/test installs the lock"]


@pytest.fixture(scope="session")
def small_pre_experiment(tmp_path_factory):
    """The pre-experiment of a 4-unit creature, short (10 intervals per pattern), cached in a temp folder.

    Its repertoires fit any 4-unit physics with the default constants: the episode length
    is not part of the cache key.
    """
    return run_pre_experiment(
        CreatureConfig(n_units=SMALL_CREATURE_UNITS), settings=PreExperimentConfig(intervals_per_pattern=10),
        cache_dir=tmp_path_factory.mktemp("cache"),
    )


def pretend(monkeypatch, package: str) -> None:
    """Pretends ``package`` is installed at version 9.9.9."""
    real = provenance_module._version
    monkeypatch.setattr(provenance_module, "_version", lambda name: "9.9.9" if name == package else real(name))
