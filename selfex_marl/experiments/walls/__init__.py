"""The walls (``selfex walls``): how the controllers fare near the arena's walls."""
