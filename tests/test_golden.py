"""The behaviour stays bit for bit: short runs and the wire format against committed files.

``tests/golden/`` holds what the command lines of ``commands.json`` wrote (SelfEx runs of
seeds 0-2 in-process and over tcp, which must write the same bytes, and the pattern
baselines) and ``wire.hex``, the frames of ``wire_samples.py``. A change of behaviour on
purpose (new physics, say) regenerates them with ``scripts/regenerate-golden``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from selfex_marl.cli import main

GOLDEN = Path(__file__).parent / "golden"
COMMANDS = json.loads((GOLDEN / "commands.json").read_text())["commands"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("golden-cache")


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c[:3] + c[-2:]))
def test_the_command_writes_the_golden_bytes(command, cache, tmp_path, capsys):
    argv = [part.format(out=tmp_path, cache=cache) for part in command]
    assert main(argv) == 0, capsys.readouterr()
    written = [Path(part) for part in argv if part.startswith(str(tmp_path))]
    assert written
    for path in written:
        assert path.read_bytes() == (GOLDEN / path.name).read_bytes(), f"{path.name} differs from tests/golden"


def test_the_wire_format_is_unchanged():
    spec = importlib.util.spec_from_file_location("wire_samples", GOLDEN / "wire_samples.py")
    samples = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(samples)
    expected = (GOLDEN / "wire.hex").read_text().split()
    assert [frame.hex() for frame in samples.frames()] == expected
