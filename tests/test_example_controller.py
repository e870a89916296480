"""The example controller of examples/phase_oscillator, installed by its entry point the way pip
would, run through ``selfex run`` in both transports, recorded to rerun, and checked by the kit."""

from __future__ import annotations

import importlib
import json
import tomllib
from pathlib import Path

import pytest

from tests.golden_compare import without_provenance
from rerun.chunk import RrdReader

from selfex_marl.runtime.registry import ENTRY_POINT_GROUP, available_controllers, resolve_controller
from selfex_marl.cli import main
from selfex_marl.telemetry import entities
from selfex_marl.testing import check_decentralised

EXAMPLE = Path(__file__).parents[1] / "examples" / "phase_oscillator"


@pytest.fixture
def installed(tmp_path, monkeypatch):
    """The example on ``sys.path`` with a ``.dist-info`` holding the entry points of its pyproject.toml.

    This is what ``pip install`` leaves behind for importlib.metadata, without building or
    touching the venv; ``PYTHONPATH`` carries it to the agent processes of a tcp run.
    """
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    dist = tmp_path / "site" / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    points = project["entry-points"][ENTRY_POINT_GROUP]
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n" + "".join(f"{k} = {v}\n" for k, v in points.items()))
    paths = [str(EXAMPLE), str(tmp_path / "site")]
    for path in paths:
        monkeypatch.syspath_prepend(path)
    monkeypatch.setenv("PYTHONPATH", ":".join(paths))
    importlib.invalidate_caches()
    return points


def test_the_entry_point_is_found_by_name(installed):
    assert installed == {"oscillator": "phase_oscillator:make_agents"}
    assert available_controllers()["oscillator"] == "entry point phase_oscillator:make_agents (phase-oscillator)"
    assert resolve_controller("oscillator").factory is importlib.import_module("phase_oscillator").make_agents


def test_selfex_run_runs_it_in_both_transports_and_records_it(installed, tmp_path, capsys):
    written = {}
    for transport in ("inprocess", "tcp"):
        out = tmp_path / transport
        argv = ["--physics", "n_units=3", "run", "--controller", "oscillator", "--intervals", "3",
                "--controller-config", '{"coupling": 0.8}', "--transport", transport,
                "--json", f"{out}.json", "--messages", f"{out}.jsonl"]
        assert main(argv + (["--rrd", f"{out}.rrd"] if transport == "inprocess" else [])) == 0, capsys.readouterr()
        written[transport] = (without_provenance(json.loads(Path(f"{out}.json").read_text())),
                              Path(f"{out}.jsonl").read_bytes())
    assert written["tcp"] == written["inprocess"]  # every bit: json's floats round-trip exactly
    run = written["inprocess"][0]
    assert run["controller"] == "oscillator" and run["intervals"] == 3 and run["failure"] is None
    lines = [json.loads(line) for line in written["inprocess"][1].decode().splitlines()]
    assert len(lines) == 3 * 4 and {line["type"] for line in lines} == {"Phase"}  # 4 directed pairs
    arrows = sum(chunk.to_record_batch().num_rows for chunk in RrdReader(tmp_path / "inprocess.rrd").stream()
                 if chunk.entity_path == entities.MESSAGES and not chunk.is_static)
    assert arrows == 3  # one row of arrows per interval


def test_a_bad_option_is_named(installed, capsys):
    argv = ["--physics", "n_units=3", "run", "--controller", "oscillator", "--controller-config", '{"gain": 1}']
    assert main(argv) == 2
    assert "unknown oscillator setting(s) ['gain']" in capsys.readouterr().err


def test_the_kit_passes_it(installed):
    report = check_decentralised("oscillator", n_units=3, intervals=3, transport="tcp")
    assert report.message_types == {"Phase": 12}


def test_its_messages_are_drawn_in_their_own_colour(installed):
    import numpy as np

    from phase_oscillator import Phase
    from selfex_marl.telemetry.recorder import OTHER_MESSAGE_COLOUR, message_arrows

    positions = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    _, _, colours = message_arrows([Phase("unit_0", "unit_1", 0, 0.5)], positions, {"unit_0": 0, "unit_1": 1}, 1.0)
    assert colours.tolist() == [list(OTHER_MESSAGE_COLOUR)]


def test_over_tcp_it_carries_on_when_a_neighbour_is_killed(installed, tmp_path, capsys):
    """Any controller, not only SelfEx: the killed unit's neighbours drop it and go on talking to the others."""
    out, log = tmp_path / "run.json", tmp_path / "messages.jsonl"
    argv = ["--physics", "n_units=4", "run", "--controller", "oscillator", "--intervals", "4", "--transport", "tcp",
            "--inject-fault", "kill:unit_1@2", "--json", str(out), "--messages", str(log)]
    assert main(argv) == 0, capsys.readouterr()
    run = json.loads(out.read_text())
    assert run["failure"] is None and run["intervals"] == 4
    assert run["faults"] == [{"agent": "unit_1", "interval": 2, "kind": "kill"},
                             {"agent": "unit_0", "interval": 2, "kind": "neighbour_lost", "neighbour": "unit_1"},
                             {"agent": "unit_2", "interval": 2, "kind": "neighbour_lost", "neighbour": "unit_1"}]
    sent = [json.loads(line) for line in log.read_text().splitlines()]
    late = {(m["interval"], m["sender"], m["receiver"]) for m in sent if m["interval"] >= 2}
    assert not [pair for pair in late if "unit_1" in pair[1:]]  # nothing reaches or leaves the dead unit
    assert {(i, a, b) for i in (2, 3) for a, b in [("unit_2", "unit_3"), ("unit_3", "unit_2")]} <= late
