"""Figures of the discharging scenario (paper Figs. 6-7), redrawn from ``results.json`` alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lgtc.experiments.common import nan_array, read_json, snapshot_from_dict

EXPERIMENT = "discharge"
AGENT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#e377c2")


def _fmt_time(t: float | None) -> str:
    return "not re-covered" if t is None else f"{t:.2f} s"


def plot_discharge(results: str | Path, out: str | Path | None = None) -> list[Path]:
    """Redraw ``discharge_states.png`` (value-network states, normalized projections, with
    the drain marked; uncovered consumers over time for every method) and
    ``discharge_snapshots.png`` (the policy run before the drain, just after, at the end)
    into ``out`` (default: the JSON's folder)."""
    from lgtc.env.render import draw
    from lgtc.eval.plots import plt, save_figure

    d = read_json(results, EXPERIMENT)
    folder = Path(out) if out is not None else Path(results).parent
    runs = d["runs"]
    main = runs[d["method"]]
    dt, s = float(d["dt"]), int(d["drain_step"])
    t_drain = s * dt
    panels = [k for k in ("value_projection_ones", "value_projection_pc1") if k in main]
    fig, axes = plt.subplots(len(panels) + 1, 1, figsize=(9, 2.6 * (len(panels) + 1)), sharex=True)
    axes = np.atleast_1d(axes)
    titles = {
        "value_projection_ones": "value-network state, normalized projection on 1/sqrt(F)",
        "value_projection_pc1": "value-network state, normalized projection on the first principal direction",
    }
    drained = int(main["drained_agent"])
    for ax, key in zip(axes, panels):
        proj = nan_array(main[key])
        t = np.arange(proj.shape[0]) * dt
        for i in range(proj.shape[1]):
            ax.plot(t, proj[:, i], color=AGENT_COLORS[i % len(AGENT_COLORS)], lw=1.3,
                    ls="--" if i == drained else "-",
                    label=f"agent {i}" + (" (drained)" if i == drained else ""))  # fmt: skip
        ax.axvline(t_drain, color="k", lw=1, ls=":")
        ax.set(ylabel="<x_i/|x_i|, u>", title=titles[key])
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
    if panels:
        axes[0].legend(fontsize=7, ncol=3)
    ax = axes[-1]
    for k, (name, r) in enumerate(runs.items()):
        u = np.asarray(r["uncovered"], dtype=float)
        t = (np.arange(len(u)) + 1) * dt
        ax.step(t, u + 0.04 * k, where="post", lw=1.3,
                color="black" if name == "expert" else "#d62728",
                label=f"{name}: reallocation {_fmt_time(r['reallocation_time_s'])}")  # fmt: skip
    ax.axvline(t_drain, color="k", lw=1, ls=":")
    ax.set(xlabel="time (s)", ylabel="uncovered consumers",
           title=f"consumers with outstanding demand and no active agent in their area (drain at {t_drain:g} s)")  # fmt: skip
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if d.get("state_note"):
        fig.suptitle(d["state_note"], fontsize=8)
    files = [save_figure(fig, folder / "discharge_states.png")]

    snaps = main["snapshots"]
    keys = sorted(snaps, key=int)
    labels = ["before the drain", "after the drain", "end"]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.6 * len(keys) + 1.6, 4.6))
    for j, (ax, k) in enumerate(zip(np.atleast_1d(axes), keys)):
        snap = snapshot_from_dict(snaps[k])
        draw(ax, snap, legend=j == len(keys) - 1)
        lab = labels[j] if len(keys) == 3 else f"step {k}"
        ax.set_title(f"t = {int(k) * dt:.1f} s ({lab})", fontsize=9)
    fig.suptitle(
        f"{d['method']}{' + CBF' if d['cbf'] else ''}: agent {drained} drained at {t_drain:g} s; "
        f"reallocation {_fmt_time(main['reallocation_time_s'])}",
        fontsize=10,
    )
    files.append(save_figure(fig, folder / "discharge_snapshots.png"))
    return files
