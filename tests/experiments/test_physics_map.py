"""``selfex calibrate --map``: the knob map's variants, shifts, summaries, table, figure and CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.experiments.calibration import constants as calibration
from selfex_marl.experiments.calibration import knob_map as physics_map
from selfex_marl.experiments.calibration.constants import PAPER_TARGETS, CalibrationPhysicsError
from selfex_marl.experiments.calibration.figures import goal_score, plot_family_search, plot_knob_map
from selfex_marl.experiments.calibration.knob_map import KNOB_VARIANTS, format_map, knob_map, variant_physics
from selfex_marl.patterns import PATTERN_NAMES


def _fake_measure(physics, intervals, condition=None, seed=0, names=PATTERN_NAMES):
    """Table 2 scaled by force_scale / 20; Type2 doubled on a twist joint; a blow-up at 4 noslip iterations."""
    if physics.noslip_iterations == 4:
        raise CalibrationPhysicsError("Type1: physics blow-up")
    twist = 2.0 if physics.joint == "twist" else 1.0
    return {n: PAPER_TARGETS[n] * physics.force_scale / 20 * (twist if n == "Type2" else 1.0) for n in names}


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(calibration, "measure_patterns", _fake_measure)


def test_every_variant_is_a_valid_physics_on_the_default():
    for knob, value, fields in KNOB_VARIANTS:
        physics = variant_physics(CreatureConfig(), fields)
        assert physics != CreatureConfig(), (knob, value)
        assert knob in fields


def test_scaled_constants_multiply_the_base_and_others_replace_it():
    base = CreatureConfig(force_scale=10.0)
    assert variant_physics(base, {"force_scale": 1.25}).force_scale == 12.5
    assert variant_physics(base, {"condim": 4}).condim == 4
    with pytest.raises(ConfigError, match="bend_limit"):
        variant_physics(CreatureConfig(joint="twist"), {"bend_limit": 10.0})


def test_shifts_are_log_ratios_by_hand():
    def summary(**means):
        return {"patterns": {n: {"mean": means.get(n, 0.2)} for n in PATTERN_NAMES}}
    shift = physics_map.shifts(summary(Type2=0.4, Type4=0.1), summary())
    assert shift["Type2"] == pytest.approx(math.log(2)) and shift["Type4"] == pytest.approx(math.log(0.5))
    assert shift["Type1"] == 0.0
    assert physics_map.shifts(summary(Type1=0.0), summary(Type1=0.0))["Type1"] == 0.0  # both at the floor


def test_knob_map_measures_each_variant_against_the_base(fake):
    variants = [("joint", "twist", {"joint": "twist"}), ("force_scale", "× 1.25", {"force_scale": 1.25}),
                ("noslip_iterations", "4", {"noslip_iterations": 4}),
                ("bend_limit", "on a twist", {"joint": "twist", "bend_limit": 10.0})]
    seen = []
    result = knob_map(CreatureConfig(force_scale=20.0), conditions=2, intervals=3, variants=variants,
                      progress=seen.append)
    assert result["settings"] == {"conditions": 2, "intervals": 3, "seed": 0}
    assert result["base"]["patterns"]["Type4"]["mean"] == pytest.approx(0.33)
    twist, force, noslip, invalid = result["rows"]
    assert twist["shift"]["Type2"] == pytest.approx(math.log(2)) and twist["shift"]["Type4"] == pytest.approx(0)
    assert twist["contrast"] == pytest.approx(math.log(2))
    assert twist["common"] == pytest.approx(math.log(2) / 5)
    assert twist["measurable"]  # every start alike: any move leaves the (empty) interval
    assert all(s == pytest.approx(math.log(1.25)) for s in force["shift"].values())
    assert force["contrast"] == pytest.approx(0) and force["common"] == pytest.approx(math.log(1.25))
    assert "Type1" in noslip["physics_error"] and "summary" not in noslip
    assert "bend_limit" in invalid["invalid"]
    assert len(seen) == 4 and seen[0].startswith("| joint | twist |")
    table = format_map(result)
    assert "| Table 2 | | 0.26 | 0.21 | 0.21 | 0.33 | 0.25 | +1.00 |" in table
    assert "| noslip_iterations | 4 | blew up |" in table and "invalid here" in table
    assert "| force_scale | × 1.25 | 0.325 (+25%) |" in table


def test_a_base_that_blows_up_is_reported(monkeypatch):
    def blow_up(*args, **kwargs):
        raise CalibrationPhysicsError("Type2: physics blow-up")
    monkeypatch.setattr(calibration, "measure_patterns", blow_up)
    with pytest.raises(CalibrationPhysicsError, match="the physics itself: Type2"):
        knob_map(CreatureConfig(), conditions=1, intervals=1)


def test_knob_map_refuses_bad_sizes():
    with pytest.raises(ValueError, match="intervals"):
        knob_map(CreatureConfig(), conditions=1, intervals=0)
    with pytest.raises(ValueError, match="count"):
        knob_map(CreatureConfig(), conditions=0, intervals=1)


def test_the_figures_draw(fake, tmp_path):
    result = knob_map(CreatureConfig(), conditions=1, intervals=1, variants=KNOB_VARIANTS[:3] + KNOB_VARIANTS[17:18])
    assert plot_knob_map(tmp_path / "map" / "knobs.png", result).stat().st_size > 10_000
    report = {"trials": 3, "complete": 2, "pruned": 1, "physics_errors": 0, "seconds": 90.0,
              "settings": {"rungs": ["1x1"]}, "convergence": [[0, 0.9], [1, 0.5], [2, 0.5]],
              "scored": [[0, "ball", 0.9, 1.2, -0.3], [1, "twist", 0.5, 0.4, None]]}
    assert plot_family_search(tmp_path / "convergence.png", report).stat().st_size > 10_000
    # the goal's edge: every pattern 20 % low and τ = 0.6
    assert goal_score() == pytest.approx(-math.log(0.8) + 0.25 * 0.4)


def _selfex(*args: str) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("selfex")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "selfex_marl.cli"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=300)


def test_cli_map_end_to_end(tmp_path):
    out, figure = tmp_path / "map.json", tmp_path / "map.png"
    result = _selfex("--physics", "n_units=3", "calibrate", "--map", "--conditions", "1", "--intervals", "1",
                     "--json", str(out), "--figure", str(figure))
    assert result.returncode == 0, result.stderr
    written = json.loads(out.read_text())
    assert [(r["knob"], r["value"]) for r in written["rows"]] == [(k, v) for k, v, _ in KNOB_VARIANTS]
    assert "provenance" in written and figure.stat().st_size > 10_000
    assert "| joint | twist (rotation about X only) |" in result.stdout


def test_cli_map_refuses_bad_combinations(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = _selfex("calibrate", "--map", "--figure", str(blocker / "map.png"))
    assert result.returncode == 2 and "--figure" in result.stderr and "cannot be written" in result.stderr
    result = _selfex("calibrate", "--map", "--space", "family")
    assert result.returncode != 0 and "--space family is for --trials" in result.stderr
    result = _selfex("calibrate", "--evaluate", "--figure", str(tmp_path / "x.png"))
    assert result.returncode != 0 and "--figure needs --map" in result.stderr
