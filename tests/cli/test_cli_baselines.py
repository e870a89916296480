"""``selfex baselines`` end to end, as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys

from selfex_marl.patterns import PATTERN_NAMES


def selfex(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "selfex_marl.cli", *args],
        capture_output=True, text=True, timeout=300, cwd=cwd,
    )


def test_baselines_prints_table_2_and_writes_json(tmp_path):
    out = tmp_path / "nested" / "baselines.json"
    result = selfex("baselines", "--intervals", "2", "--seed", "1", "--json", str(out))
    assert result.returncode == 0, result.stderr
    for name in PATTERN_NAMES:
        assert f"| {name} |" in result.stdout
    data = json.loads(out.read_text())
    provenance = data.pop("provenance")
    assert provenance["mujoco"] and provenance["numpy"] and provenance["cpu"]
    assert list(data) == list(PATTERN_NAMES)
    assert data["Type3"]["energy"] == 10.0
    assert all(set(row) == {"energy", "avg_delta_s"} and row["avg_delta_s"] >= 0 for row in data.values())


def test_baselines_refuses_an_unwritable_path_before_running(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = selfex("baselines", "--intervals", "50", "--json", str(blocker / "out.json"))
    assert result.returncode == 2
    assert "cannot be written" in result.stderr and "out.json" in result.stderr
    assert "| Type1 |" not in result.stdout  # nothing ran


def test_physics_override_and_bad_value_are_named():
    result = selfex("--physics", "n_units=1", "baselines", "--intervals", "1")
    assert result.returncode == 2 and "n_units" in result.stderr
    result = selfex("--physics", "bogus=1", "baselines", "--intervals", "1")
    assert result.returncode == 2 and "bogus" in result.stderr


def test_selfex_override_is_parsed_and_bad_fields_are_named():
    from selfex_marl.agents.config import SelfExConfig
    from selfex_marl.cli.main import _override

    assert _override("roulette_k=none") == ("roulette_k", None)
    assert _override("mutation=false") == ("mutation", False)
    assert _override("k_ext=0") == ("k_ext", 0)
    config = SelfExConfig.from_dict(dict([_override("k_ext=0"), _override("environment_term=similarity")]))
    assert config.k_ext == 0 and config.environment_term == "similarity"
    assert SelfExConfig.from_dict(dict([_override("expected_update=none")])).expected_update == "none"
    result = selfex("--selfex", "k_exp=1", "run", "--intervals", "1")
    assert result.returncode == 2 and "k_exp" in result.stderr
