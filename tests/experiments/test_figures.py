"""Figure 7 as a reader sees it: the right words, a legend off the data, coinciding lines told apart."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import pytest  # noqa: E402

from selfex_marl.experiments.common import figures  # noqa: E402


def record(energy):
    return {"result": {"per_interval": {"energy": list(energy)}}}


@pytest.fixture
def drawn(monkeypatch, tmp_path):
    """Draws Figure 7 and hands back the matplotlib figure instead of closing it."""
    kept = {}
    monkeypatch.setattr(figures, "save_figure", lambda fig, path: kept.setdefault("fig", fig))
    patterns = {"Type3": record([10.0] * 20), "Type2": record([15.0] * 20), "Type5": record([15.0] * 20)}

    def draw(runs: int):
        figures.figure7(tmp_path / "f7.png", [record([12.0 + i] * 20) for i in range(runs)], patterns)
        return kept.pop("fig")
    return draw


def legend_texts(fig):
    (legend,) = fig.legends
    return [text.get_text() for text in legend.get_texts()]


def test_one_run_is_called_one_run(drawn):
    assert "SelfEx, one run" in legend_texts(drawn(1))
    texts = legend_texts(drawn(3))
    assert "SelfEx, mean of 3 runs" in texts and "SelfEx, each run" in texts


def test_the_legend_lies_outside_both_plots(drawn):
    fig = drawn(2)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    assert all(ax.get_legend() is None for ax in fig.axes)
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent(renderer))


def test_coinciding_patterns_have_distinct_markers_and_say_so(drawn):
    fig = drawn(1)
    assert "Type5 (same line as Type2)" in legend_texts(fig)
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    type2, type5 = lines["Type2"], lines["Type5 (same line as Type2)"]
    assert type2.get_marker() != type5.get_marker()
    assert type2.get_markevery()[0] != type5.get_markevery()[0]  # the markers sit at different intervals
