"""``selfex run --transport tcp --verify``: a real tcp run against its in-process twin."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from selfex_marl.cli import main
from selfex_marl.testing import check_decentralised

HERE = Path(__file__).parent
EXAMPLE = HERE.parent.parent / "examples" / "phase_oscillator"


@pytest.fixture(autouse=True)
def on_path(monkeypatch):
    """``cheats`` and the example importable by name in this process, for the test only."""
    for folder in (EXAMPLE, HERE):
        monkeypatch.syspath_prepend(str(folder))
    before = set(sys.modules)
    yield
    for name in ("cheats", "phase_oscillator"):
        if name not in before:
            sys.modules.pop(name, None)

RUN = ("--physics", "n_units=3", "run", "--intervals", "2", "--transport", "tcp", "--verify")


@pytest.fixture
def importable(monkeypatch):
    """Makes ``cheats`` and the example importable in the agent processes (they inherit the environment)."""
    monkeypatch.setenv("PYTHONPATH", f"{HERE}:{EXAMPLE}")


def test_an_honest_controller_agrees_with_its_twin(capsys, importable):
    assert main([*RUN, "--controller", "Type3"]) == 0
    assert main([*RUN, "--controller", "phase_oscillator:make_agents"]) == 0
    out = capsys.readouterr().out
    assert "verify: the in-process twin agrees bit for bit: 2 intervals, 0 messages" in out
    assert "verify: the in-process twin agrees bit for bit: 2 intervals, 8 messages" in out


def test_a_controller_whose_messages_differ_by_transport_is_named_by_interval_agent_and_message(capsys, importable):
    assert main([*RUN, "--controller", "cheats:make_per_transport"]) == 3
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert ("--verify: the tcp run differs from its in-process twin (same controller, config and seed), tcp vs "
            "in-process: the messages; the first difference at interval 0: message 0, unit_0's Census to unit_1, "
            "built: 1 vs 3") in err


def test_a_controller_honest_only_when_the_kit_watches_passes_the_kit_and_is_caught_by_verify(capsys, importable):
    check_decentralised("cheats:make_honest_when_watched", n_units=3, intervals=2)  # every check passes
    assert main([*RUN, "--controller", "cheats:make_honest_when_watched"]) == 3
    err = capsys.readouterr().err
    assert "the trajectories" in err and "the first difference at interval 0: unit_" in err


def test_verify_is_refused_without_tcp_or_with_a_fault(capsys):
    assert main(["--physics", "n_units=3", "run", "--intervals", "2", "--verify"]) == 2
    assert "--verify needs --transport tcp" in capsys.readouterr().err
    assert main([*RUN, "--inject-fault", "kill:unit_1@1"]) == 2
    assert "drop --inject-fault" in capsys.readouterr().err
