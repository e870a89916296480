"""SelfEx-MARL: idiotypic-network controllers for a MuJoCo chain-of-cubes creature."""

__version__ = "0.1.0"
