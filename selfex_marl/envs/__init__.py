"""The world: the MuJoCo model of the creature and its PettingZoo environment."""

from selfex_marl.envs.creature import CreatureEnv

__all__ = ["CreatureEnv"]
