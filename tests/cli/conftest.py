"""What the command-line tests share: a guard that no work starts before a refusal, and the refusal itself."""

from __future__ import annotations

import pytest

from selfex_marl.cli import main
from selfex_marl.runtime import pre_experiment


@pytest.fixture
def no_pre_experiment(monkeypatch):
    """Fails the test if the pre-experiment's patterns start running."""
    def refuse(*args, **kwargs):
        raise AssertionError("the pre-experiment ran before the refusal")
    monkeypatch.setattr(pre_experiment, "record_patterns", refuse)


def refused(capsys, *argv: str) -> str:
    """Runs ``selfex argv`` in-process; returns its error line, asserting exit 2 and no traceback."""
    assert main(list(argv)) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]
