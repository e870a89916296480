"""The choice of engine: :func:`make_engine` builds the one ``CreatureConfig.engine`` names
(``envs/engine.py`` says what an engine does)."""

from __future__ import annotations

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.engine import Engine


class EngineMissing(ImportError):
    """The engine a config names is not installed; the message names the extra to install."""


def make_engine(physics: CreatureConfig) -> Engine:
    """Builds the engine ``physics.engine`` names, with the creature of ``physics``.

    Raises:
        EngineMissing: that engine's package is not installed.
    """
    if physics.engine == "bullet":
        try:
            from selfex_marl.envs.bullet_engine import BulletEngine  # PyBullet only when asked
        except ModuleNotFoundError as exc:
            if exc.name != "pybullet":
                raise
            raise EngineMissing("engine='bullet' needs PyBullet: pip install 'selfex-marl[bullet]' "
                                "(scripts/test installs it)") from None
        return BulletEngine(physics)
    from selfex_marl.envs.mujoco_engine import MujocoEngine

    return MujocoEngine(physics)
