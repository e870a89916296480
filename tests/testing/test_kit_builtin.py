"""The kit on a built-in by name: it prepares the controller as the runner does (SelfEx finds its pre-experiment)."""

from selfex_marl.testing import check_decentralised


def test_selfex_by_name_is_prepared_and_passes(tmp_path):
    report = check_decentralised("selfex", n_units=3, intervals=2, transport="inprocess", jitter=0.0,
                                 options={"cache_dir": str(tmp_path)})
    assert {"references", "traffic", "round trip", "determinism"} <= set(report.checks)
    assert list(tmp_path.glob("pre_experiment-*.npz"))  # its prepare ran the pre-experiment into that cache
