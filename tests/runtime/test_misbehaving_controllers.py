"""A controller that raises, blocks, or answers nonsense fails cleanly: named, bounded, what was measured kept."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from selfex_marl.agents.controller import checked_force
from selfex_marl.cli import main
from selfex_marl.config import CreatureConfig
from selfex_marl.runtime.runner import run_episode

HERE = Path(__file__).parent / "misbehaving"
SMALL = ("--physics", "n_units=3")


@pytest.fixture
def misbehaving(monkeypatch):
    """The misbehaving controllers' module, importable, with a 1.5 s "blocking" call."""
    monkeypatch.syspath_prepend(str(HERE))
    import misbehaving

    monkeypatch.setattr(misbehaving, "DELAY", 1.5)
    return misbehaving


@pytest.mark.parametrize(("controller", "message"), [
    ("misbehaving:make_raising", "failed: RuntimeError: the factory broke"),
    ("raises_on_import:make_agents", "could not be loaded: RuntimeError: this module cannot be imported"),
    ("syntax_error:make_agents", "could not be loaded: SyntaxError"),
    ("os:getcwd", "failed: TypeError"),
])
@pytest.mark.parametrize("command", ["run", "check-decentralised"])
def test_a_broken_factory_or_module_is_named(capsys, misbehaving, controller, message, command):
    argv = [*SMALL, command, "--controller", controller]
    if command == "check-decentralised":
        argv += ["--transport", "inprocess"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"{controller}" in err and message in err


@pytest.mark.parametrize(("controller", "message"), [
    ("misbehaving:make_nan", "act returned [nan, 0.0, 0.0]; every value must be finite"),
    ("misbehaving:make_inf", "act returned [0.0, inf, 0.0]"),
    ("misbehaving:make_huge", "act returned [1e+39, 0.0, 0.0]; every value must be finite and within float32"),
    ("misbehaving:make_dict_report", "TypeError: end_interval returned a dict; it must return an IntervalReport"),
])
def test_a_bad_answer_fails_the_agent_and_the_measured_intervals_are_written(tmp_path, capsys, misbehaving,
                                                                             controller, message):
    out = tmp_path / "run.json"
    assert main([*SMALL, "run", "--controller", controller, "--intervals", "6", "--json", str(out)]) == 1
    assert "Traceback" not in capsys.readouterr().err
    written = json.loads(out.read_text())
    assert message in written["failure"] and "unit_0" in written["failure"]
    assert written["intervals"] >= misbehaving.BAD_FROM - 1
    assert len(written["per_interval"]["energy"]) == written["intervals"]


def test_a_blocking_act_fails_after_the_reply_timeout(misbehaving):
    start = time.monotonic()
    result = run_episode("misbehaving:make_blocking_act", CreatureConfig(n_units=3, max_intervals=5),
                         reply_timeout=0.3)
    assert time.monotonic() - start < 5
    assert "unit_0 failed: CallTimeout: held the event loop for over 0.3 s" in result.failure
    assert result.metrics.intervals == misbehaving.BAD_FROM


def test_a_blocking_factory_fails_after_the_reply_timeout(misbehaving):
    with pytest.raises(ValueError, match="failed: CallTimeout: did not return within 0.3 s"):
        run_episode("misbehaving:make_blocking", CreatureConfig(n_units=3, max_intervals=2), reply_timeout=0.3)


def test_a_slow_but_healthy_episode_is_not_stopped_by_the_watchdog():
    """A long physics phase holds the loop too, but no agent is inside a call then."""
    result = run_episode("Type1", CreatureConfig(n_units=3, max_intervals=2, t_eval=60.0), reply_timeout=0.1)
    assert result.failure is None and result.metrics.intervals == 2


@pytest.mark.parametrize("force", [[1, 2], "abc", [1j, 0, 0], [[0, 0, 0]], None, [0.0, -4e38, 0.0]])
def test_checked_force_refuses_what_is_not_three_finite_numbers(force):
    with pytest.raises(ValueError, match="act returned"):
        checked_force(force)
