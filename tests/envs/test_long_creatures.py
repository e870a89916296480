"""Long creatures with the defaults: the arena grows with the chain; the scale-like friction."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from selfex_marl.config import ConfigError, CreatureConfig
from selfex_marl.envs import creature_v0
from selfex_marl.envs.creature import CreatureEnv


@pytest.mark.parametrize(("n", "side"), [(2, 40.0), (10, 40.0), (20, 80.0), (80, 320.0), (100, 400.0)])
def test_the_default_arena_grows_with_the_creature(n, side):
    config = CreatureConfig(n_units=n)
    assert config.arena_size is None
    assert config.arena_side == side and config.arena_half == side / 2


def test_an_explicit_arena_is_kept_and_checked():
    assert CreatureConfig(n_units=10, arena_size=25.0).arena_side == 25.0
    with pytest.raises(ConfigError, match="arena_size"):
        CreatureConfig(n_units=80, arena_size=40.0)  # a 96-edge chain in a 40-edge arena
    with pytest.raises(ConfigError, match="arena_size"):
        CreatureConfig(arena_size=float("nan"))


def test_the_walls_stand_at_the_arena_side():
    env = creature_v0.parallel_env(n_units=80)
    east = env.model.geom("wall_east")
    assert east.pos[0] - east.size[0] == pytest.approx(env.config.arena_half)
    env.close()


def test_an_80_cube_creature_steps_with_the_defaults():
    env = creature_v0.parallel_env(n_units=80)
    observations, _ = env.reset(seed=0)
    assert len(observations) == 80
    rng = np.random.default_rng(0)
    _, _, _, truncations, infos = env.step({a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents})
    assert "physics_error" not in infos["unit_79"] and not any(truncations.values())
    positions = env.unit_positions()
    assert np.all(np.abs(positions[:, :2]) < env.config.arena_half)
    env.close()


def test_selfex_cli_runs_an_80_cube_creature_with_no_other_argument(tmp_path):
    script = Path(sys.executable).with_name("selfex")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "selfex_marl.experiments.cli"]
    out = tmp_path / "run.json"
    result = subprocess.run([*command, "--physics", "n_units=80", "run", "--controller", "Type1", "--intervals", "1",
                             "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert json.loads(out.read_text())


def _slide(scale_friction: float, force: list[float]) -> np.ndarray:
    """How far a straight 2-cube chain moves in one phase under ``force`` (paper axes) on every cube."""
    env = CreatureEnv(CreatureConfig(n_units=2, friction=1.0, floor_friction=0.4, scale_friction=scale_friction,
                                     force_scale=8.0, viscosity=1.0, joint_damping=0.5))
    env.reset(seed=0)
    start = env.unit_positions()
    env.step({a: np.array(force, np.float32) for a in env.agents})
    return (env.unit_positions() - start).mean(axis=0)


def test_scale_friction_holds_a_chain_across_and_not_along():
    along_free, along_scaled = _slide(0.0, [1, 0, 0])[0], _slide(1.0, [1, 0, 0])[0]
    across_free, across_scaled = -_slide(0.0, [0, 0, 1])[1], -_slide(1.0, [0, 0, 1])[1]  # paper +Z = MuJoCo -y
    assert along_free > 0.3 and across_free > 0.3  # isotropic floor: both ways slide
    assert along_scaled == pytest.approx(along_free, rel=0.02)  # along the chain: unchanged
    assert across_scaled < 0.2 * across_free  # across: 8 N < (0.4 + 1) m g, held but for the smoothed creep


def test_scale_friction_is_deterministic():
    assert np.array_equal(_slide(0.6, [0.3, 0.2, 0.5]), _slide(0.6, [0.3, 0.2, 0.5]))
