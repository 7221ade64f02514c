"""Table, figure and summary of the adaptation suite (``lgtc.experiments.adapt``), from its
``results.json`` alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lgtc.experiments.common import read_json

EXPERIMENT = "adapt"
#: The keys of ``docs/results/adapt.json`` per scenario and method.
SUMMARY_KEYS = (
    "events", "recover_rate", "recover_median_s", "recover_p90_s",
    "recover_median_s_of_recovered", "uncovered_by_event", "covered_before", "demand_after",
    "demand_after_over_expert", "collisions", "collisions_after", "wall_s", "cpu_s",
)  # fmt: skip
#: Keys added after the first results were written (absent from older results.json).
SERVED_KEYS = ("recover_served_rate", "recover_served_median_s")


def _s(t: float | None) -> str:
    return "never" if t is None else f"{t:.2f}"


def fmt(v: float | None, spec: str) -> str:
    """``v`` formatted, or '-' where there is no value (no event took place: None or NaN)."""
    return "-" if v is None or v != v else format(v, spec)


def adapt_table(res: dict) -> str:
    """A Markdown table: one row per scenario and method."""
    lines = [
        "| scenario | method | events | re-cover rate | median (s) | p90 (s) | median of re-covered (s) "
        "| covered before | uncovered by the event | demand after / expert | collisions (after) "
        "| served re-cover rate (median s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, sc in res["scenarios"].items():
        for label, m in sc["methods"].items():
            lines.append(
                f"| {name} | {label} | {m['events']} | {fmt(m['recover_rate'], '.2f')} | "
                f"{_s(m['recover_median_s'])} | {_s(m['recover_p90_s'])} | "
                f"{_s(m['recover_median_s_of_recovered'])} | {fmt(m['covered_before'], '.2f')} | "
                f"{fmt(m['uncovered_by_event'], '.2f')} | "
                f"{fmt(m['demand_after_over_expert'], '.3f')} | {fmt(m['collisions'], '.1f')} "
                f"({fmt(m['collisions_after'], '.1f')}) | "
                f"{fmt(m.get('recover_served_rate'), '.2f')} "
                f"({_s(m['recover_served_median_s']) if 'recover_served_rate' in m else '-'}) |"
            )
    return "\n".join(lines) + "\n"


def adapt_summary(res: dict) -> dict:
    """``docs/results/adapt.json``: the keys of every scenario and method, no per-event data."""
    return {
        "experiment": EXPERIMENT,
        "checkpoints": res["checkpoints"],
        "args": res["args"],
        "scenarios": {
            name: {
                label: {k: m[k] for k in SUMMARY_KEYS + SERVED_KEYS if k in m}
                for label, m in sc["methods"].items()
            }
            for name, sc in res["scenarios"].items()
        },
    }


def plot_adapt(results: str | Path, out: str | Path | None = None) -> list[Path]:
    """``recover_times.png``: per scenario, the share of events re-covered within ``t``
    seconds (an empirical CDF; its plateau is the re-cover rate), each method beside the
    expert."""
    from lgtc.eval.plots import plt, save_figure

    d = read_json(results, EXPERIMENT)
    folder = Path(out) if out is not None else Path(results).parent
    scen = d["scenarios"]
    cols = min(3, len(scen))
    rows = -(-len(scen) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (name, sc) in zip(axes.ravel(), scen.items()):
        horizon = (sc["steps"] - 1) * d["dt"]
        for label, m in sc["methods"].items():
            t = np.sort([x for x in m["recover_times_s"] if x is not None])
            n = max(m["events"], 1)
            xs = np.concatenate([[0.0], t, [horizon]])
            ys = np.concatenate([[0.0], np.arange(1, len(t) + 1) / n, [len(t) / n]])
            style = {"color": "black", "lw": 2.0} if label == "expert" else {"lw": 1.4}
            ax.step(xs, ys, where="post", label=f"{label} ({len(t) / n:.2f})", **style)
        ax.set(title=f"{name} ({sc['n_agents']} agents, {sc['n_consumers']} consumers)",
               xlabel="time after the event (s)", ylabel="share re-covered", ylim=(0, 1.02))  # fmt: skip
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlim(0, horizon)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for ax in axes.ravel()[len(scen) :]:
        ax.axis("off")
    fig.tight_layout()
    path = folder / "recover_times.png"
    save_figure(fig, path)
    return [path]
