"""Calibration (``selfex calibrate``): the five physics constants (``constants``), the whole physics family (``family``), the knob map (``knob_map``), their report and figures."""
