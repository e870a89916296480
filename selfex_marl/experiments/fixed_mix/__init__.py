"""The best fixed mix found (``selfex fixed-mix``): an offline CMA-ES search of open-loop mixes of Table 1's pieces."""
