"""Figures from logged results: learning curves and bar charts (PNG, written atomically)."""

from __future__ import annotations

import csv
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np

from lgtc.checkpoint import publish

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save a matplotlib figure atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
        publish(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
        plt.close(fig)
    return path


def format_steps(x: float, _pos: object = None) -> str:
    """A count of environment steps as a short tick label: ``0``, ``500``, ``250k``,
    ``1.5M`` (full numbers such as ``300000`` crowd the axis until they run together)."""
    for scale, unit in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.4g}{unit}"
    return f"{x:.4g}"


def steps_axis(axis) -> None:
    """Label a matplotlib axis (``ax.xaxis``) that counts environment steps with
    ``format_steps``."""
    from matplotlib.ticker import FuncFormatter

    axis.set_major_formatter(FuncFormatter(format_steps))


def read_progress(path: str | Path) -> dict[str, list[float]]:
    """Columns of a ``progress.csv``; empty cells become NaN."""
    cols: dict[str, list[float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            for k, v in row.items():
                cols.setdefault(k, []).append(float(v) if v not in ("", None) else float("nan"))
    return cols


def learning_curve(
    runs: Mapping[str, str | Path], path: str | Path, reference: Mapping[str, float] | None = None
) -> Path:
    """Episode return and demand satisfied against environment steps, one line per run.

    ``reference`` maps a label (e.g. 'expert') to a demand-satisfied level drawn as a line.
    """
    fig, (ax_r, ax_d) = plt.subplots(1, 2, figsize=(10, 3.8))
    for label, csv_path in runs.items():
        c = read_progress(csv_path)
        pts = [
            (s, r, d)
            for s, r, d in zip(c["env_steps"], c["episode_return"], c["demand_satisfied"])
            if r == r
        ]
        if not pts:
            continue
        s, r, d = zip(*pts)
        ax_r.plot(s, r, label=label)
        ax_d.plot(s, d, label=label)
    for k, (label, level) in enumerate(sorted((reference or {}).items(), key=lambda kv: -kv[1])):
        color = plt.cm.Dark2.colors[k % 8]
        ax_d.axhline(level, ls="--", lw=1, color=color, label=f"{label} ({level:.2f})")
    ax_r.set(xlabel="environment steps", ylabel="episode return per agent", title="Return")
    ax_d.set(
        xlabel="environment steps",
        ylabel="fraction of demand met",
        title="Demand satisfied",
        ylim=(0, 1.05),
    )
    for ax in (ax_r, ax_d):
        steps_axis(ax.xaxis)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a run too short to end an episode has none
            ax.legend(fontsize=8)
    return save_figure(fig, path)


def bar_chart(
    values: Mapping[str, float], errors: Mapping[str, float] | None, path: str | Path,
    ylabel: str = "demand satisfied", title: str = "",
) -> Path:  # fmt: skip
    """A bar per method with optional error bars (std), each labelled with its value above
    its error bar."""
    names: Sequence[str] = list(values)
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(names), 3.6))
    err = [errors.get(n, 0.0) for n in names] if errors else [0.0] * len(names)
    heights = [values[n] for n in names]
    bars = ax.bar(names, heights, yerr=err if errors else None, capsize=4,
                  color=plt.cm.tab10.colors[: len(names)])  # fmt: skip
    for b, h, e in zip(bars, heights, err):
        top = h + e if h >= 0 else h - e
        ax.annotate(f"{h:.3f}", (b.get_x() + b.get_width() / 2, top), xytext=(0, 3 if h >= 0 else -3),
                    textcoords="offset points", ha="center", va="bottom" if h >= 0 else "top",
                    fontsize=8)  # fmt: skip
    ax.margins(y=0.12)  # room for the labels above the highest error bar
    ax.set(ylabel=ylabel, title=title)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path)


#: Directions tried, in order, when placing a label next to its point.
_DIRECTIONS = ((1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1))


def place_labels(ax, xy: Sequence[Sequence[float]], texts: Sequence[str], fontsize: float = 6,
                 step: float = 5.0, rings: int = 10, marker: float = 5.0) -> list:  # fmt: skip
    """Annotate point ``xy[k]`` with ``texts[k]`` so that no two labels overlap and no label
    covers a point: each label takes the first offset (8 directions, at growing distances of
    ``step`` points, with a thin leader line past the first ring) whose box meets no label
    placed before it and no point (a square of half-side ``marker`` points), the farthest one
    if none is free. Call it once the axes' limits are final: the figure is drawn, then
    its layout engine frozen, so that the measured boxes stay where they are. Returns the
    ``Annotation`` objects."""
    fig = ax.figure
    fig.canvas.draw()
    fig.set_layout_engine("none")
    renderer = fig.canvas.get_renderer()
    from matplotlib.text import Text
    from matplotlib.transforms import Bbox

    half = marker * fig.dpi / 72
    pts = ax.transData.transform(np.asarray(xy, dtype=float).reshape(-1, 2))
    obstacles = [Bbox.from_extents(px - half, py - half, px + half, py + half) for px, py in pts]
    boxes, out = [], []
    n = rings * len(_DIRECTIONS)
    for (x, y), s in zip(xy, texts):
        for k in range(n):
            (dx, dy), r = _DIRECTIONS[k % len(_DIRECTIONS)], step * (1 + k // len(_DIRECTIONS))
            t = ax.annotate(
                s, (x, y), xytext=(dx * r, dy * r), textcoords="offset points",
                fontsize=fontsize, ha="left" if dx > 0 else "right" if dx < 0 else "center",
                va="bottom" if dy > 0 else "top" if dy < 0 else "center",
                arrowprops={"arrowstyle": "-", "lw": 0.4, "color": "0.4"} if r > step else None,
                zorder=6,
            )  # fmt: skip
            t.update_positions(renderer)
            box = Text.get_window_extent(t, renderer).expanded(1.04, 1.08)  # text, not leader
            if k == n - 1 or not any(box.overlaps(b) for b in boxes + obstacles):
                break
            t.remove()
        boxes.append(box)
        out.append(t)
    return out
