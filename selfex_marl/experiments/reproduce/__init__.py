"""The reproduction (``selfex reproduce``): Table 2, the verdict, Figures 5-7 and the obstacle measures, end to end."""
