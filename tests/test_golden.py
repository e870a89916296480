"""The behaviour stays put: short runs and the wire format against committed files.

``tests/golden/`` holds what the command lines of ``commands.json`` wrote (SelfEx runs of
seeds 0-2 in-process and over tcp, and the pattern baselines) and ``wire.hex``, the frames
of ``wire_samples.py``. Another machine matches them within ``golden_compare``'s
tolerance (discrete fields exactly); on one machine the same command twice, and the tcp
run against the in-process one, agree bit for bit. A change of behaviour on purpose (new
physics, say) regenerates them with ``scripts/regenerate-golden``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from selfex_marl.cli import main
from tests.golden_compare import first_difference, read, without_provenance

GOLDEN = Path(__file__).parent / "golden"
COMMANDS = json.loads((GOLDEN / "commands.json").read_text())["commands"]


def _label(command: list[str]) -> str:
    return " ".join(command[:3]) + (" tcp" if "tcp" in command else "")


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """Runs every command once, each into its own folder: ``{label: {file name: path}}``."""
    written = {}
    for command in COMMANDS:
        out = tmp_path_factory.mktemp("golden-out")
        argv = [part.format(out=out, golden=GOLDEN) for part in command]
        assert main(argv) == 0, argv
        written[_label(command)] = {Path(p).name: Path(p) for p in argv if p.startswith(str(out))}
        assert written[_label(command)], argv
    return written


@pytest.mark.parametrize("label", [_label(c) for c in COMMANDS])
def test_the_command_writes_the_golden_outputs_within_tolerance(label, outputs):
    for name, path in outputs[label].items():
        difference = first_difference(read(GOLDEN / name), read(path))
        assert difference is None, f"{label}: {name} moved from tests/golden: {difference}"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tcp_writes_the_in_process_outputs_bit_for_bit(seed, outputs):
    inprocess, tcp = outputs[f"run --seed {seed}"], outputs[f"run --seed {seed} tcp"]
    for name in inprocess:
        assert without_provenance(read(tcp[name])) == without_provenance(read(inprocess[name])), name


def test_the_same_command_twice_gives_the_same_bits(outputs, tmp_path):
    command = COMMANDS[0]
    argv = [part.format(out=tmp_path, golden=GOLDEN) for part in command]
    assert main(argv) == 0
    for name, path in outputs[_label(command)].items():
        assert without_provenance(read(tmp_path / name)) == without_provenance(read(path)), name


def test_the_wire_format_is_unchanged():
    spec = importlib.util.spec_from_file_location("wire_samples", GOLDEN / "wire_samples.py")
    samples = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(samples)
    expected = (GOLDEN / "wire.hex").read_text().split()
    assert [frame.hex() for frame in samples.frames()] == expected
