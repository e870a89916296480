"""The search (``selfex search``): its space and settings (``space``), the study (``study``), its two objectives' reports: the Pareto front (``pareto``) and the constrained one (``constrained``)."""
