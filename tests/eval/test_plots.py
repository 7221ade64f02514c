"""Figures a newcomer reads: step axes in thousands / millions, bar labels clear of the error
bars."""

from __future__ import annotations

import csv

import pytest

import lgtc.eval.plots as plots
from lgtc.eval.plots import bar_chart, format_steps, learning_curve


def test_format_steps_uses_thousands_and_millions():
    cases = {0: "0", 500: "500", 1000: "1k", 12_288: "12.29k", 250_000: "250k",
             921_600: "921.6k", 1_000_000: "1M", 1_500_000: "1.5M", -3000: "-3k"}  # fmt: skip
    assert {x: format_steps(x) for x in cases} == cases


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plotting functions save, drawn (instead of written)."""
    figs = []

    def keep(fig, path, dpi=120):
        fig.canvas.draw()
        figs.append(fig)
        return path

    monkeypatch.setattr(plots, "save_figure", keep)
    return figs


def test_learning_curve_step_ticks_are_short(tmp_path, drawn):
    path = tmp_path / "progress.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "episode_return", "demand_satisfied"])
        for k in range(1, 31):
            w.writerow([k * 30_720, 0.1 * k, 0.02 * k])
    learning_curve({"run": path}, tmp_path / "lc.png", reference={"expert": 0.8})
    (fig,) = drawn
    for ax in fig.axes:
        labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
        assert labels and all(s == "0" or s[-1] in "kM" for s in labels), labels
        assert max(map(len, labels)) <= 5, labels  # '800k', never '800000'


def test_bar_labels_sit_above_the_error_bars(tmp_path, drawn):
    values, errors = {"a": 0.74, "b": 0.79, "c": -0.3}, {"a": 0.05, "b": 0.04, "c": 0.1}
    bar_chart(values, errors, tmp_path / "bars.png")
    (fig,) = drawn
    (ax,) = fig.axes
    r = fig.canvas.get_renderer()
    texts = {t.get_text(): t for t in ax.texts}
    assert set(texts) == {"0.740", "0.790", "-0.300"}
    for name, text in zip(values, texts.values()):
        box = text.get_window_extent(r).transformed(ax.transData.inverted())
        v, e = values[name], errors[name]
        if v >= 0:
            assert box.y0 > v + e  # above the cap
        else:
            assert box.y1 < v - e  # below it
        assert ax.get_ylim()[0] <= box.y0 and box.y1 <= ax.get_ylim()[1]  # inside the axes
