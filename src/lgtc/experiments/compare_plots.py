"""The figure and the table of ``lgtc experiment compare``, redrawn from its JSON records
alone (``runs/*.json``, ``reference.json``): paper Fig. 4 and ``compare.md``."""

from __future__ import annotations

import json
from pathlib import Path

from lgtc.algos import ALGOS
from lgtc.checkpoint import atomic_write_text
from lgtc.experiments.common import mean_std
from lgtc.experiments.compare_runs import FORMAT, METRICS, REFERENCE


def _label(algo: str) -> str:
    return ALGOS[algo].label if algo in ALGOS else algo


def load_runs(out: str | Path) -> dict[str, list[dict]]:
    """Every run record under ``out/runs``, grouped by algorithm (in ``ALGOS`` order)."""
    runs: dict[str, list[dict]] = {}
    for p in sorted(Path(out, "runs").glob("*.json")):
        r = json.loads(p.read_text())
        if r.get("format") == FORMAT and r["evals"]:
            runs.setdefault(r["algo"], []).append(r)
    order = {a: i for i, a in enumerate(ALGOS)}
    return dict(sorted(runs.items(), key=lambda kv: order.get(kv[0], len(order))))


def curves(records: list[dict], metric: str) -> tuple[list[int], list[float], list[float]]:
    """Steps, mean and std over runs of ``metric`` at each evaluation that every run reached."""
    common = set.intersection(*({e["env_steps"] for e in r["evals"]} for r in records))
    steps = sorted(common)
    by = [{e["env_steps"]: e[metric] for e in r["evals"]} for r in records]
    stats = [mean_std([b[s] for b in by]) for s in steps]
    return steps, [m for m, _ in stats], [s for _, s in stats]


def plot_compare(out: str | Path, path: str | Path | None = None) -> Path:
    """Redraw Fig. 4 from the JSON records only: mean (line) and ± one standard deviation
    (shading) over seeds of the return per agent, the demand satisfied and the collisions
    against environment steps; the expert and the heuristic (``reference.json``, when there)
    as horizontal reference lines."""
    from lgtc.eval.plots import plt, save_figure

    runs = load_runs(out)
    ref_path = Path(out) / REFERENCE
    ref = json.loads(ref_path.read_text()) if ref_path.exists() else {}
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    panels = (("return_per_agent", "episode return per agent"),
              ("demand_satisfied", "fraction of demand met"),
              ("collisions", "colliding pair-steps per episode"))  # fmt: skip
    for ax, (metric, ylabel) in zip(axes, panels):
        for algo, recs in runs.items():
            s, m, sd = curves(recs, metric)
            label = f"{_label(algo)} ({len(recs)} seeds)"
            (line,) = ax.plot(s, m, label=label)
            ax.fill_between(s, [a - b for a, b in zip(m, sd)], [a + b for a, b in zip(m, sd)],
                            color=line.get_color(), alpha=0.2)  # fmt: skip
        for name, style in (("expert", "--"), ("heuristic", ":")):
            if name in ref:
                ax.axhline(ref[name][metric], color="k", ls=style, lw=1.1,
                           label=f"{name} ({'centralized' if name == 'expert' else 'scripted'})")  # fmt: skip
        ax.set(xlabel="environment steps (thousands)", ylabel=ylabel)
        ax.xaxis.set_major_formatter(lambda x, _pos: f"{x / 1000:g}")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=max(len(labels), 1), fontsize=8,
               bbox_to_anchor=(0.5, 0.04))  # fmt: skip
    n_eval = next((r[0].get("eval_episodes") for r in runs.values() if r), None)
    fig.text(0.5, 0.005, "lines: mean over seeds; shading: ± one standard deviation over seeds"
             + (f"; each point: the deterministic policy on the same {n_eval} episodes" if n_eval else ""),
             ha="center", va="bottom", fontsize=8, color="0.3")  # fmt: skip
    fig.subplots_adjust(bottom=0.26, wspace=0.25)
    axes[0].set_title("Return (deterministic policy)")
    axes[1].set_title("Demand satisfied")
    axes[1].set_ylim(bottom=0.0)
    axes[2].set_title("Collisions")
    axes[2].set_ylim(bottom=0.0)
    return save_figure(fig, Path(path) if path else Path(out) / "compare.png")


def compare_table(out: str | Path, path: str | Path | None = None) -> str:
    """Markdown table of the final evaluation (the last one every seed reached) per method,
    mean ± std over seeds, with the training wall time up to it; written atomically to
    ``path`` (default ``out/compare.md``)."""
    rows = ["| method | seeds | env steps | return / agent | demand satisfied | collisions "
            "| training time (min) |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for algo, recs in load_runs(out).items():
        cells = []
        for metric in METRICS:
            steps, m, sd = curves(recs, metric)
            cells.append(f"{m[-1]:.3f} ± {sd[-1]:.3f}" if steps else "n/a")
        timed = all("wall_s" in e for r in recs for e in r["evals"])
        steps, m, sd = curves(recs, "wall_s") if timed else ([], [], [])
        cells.append(f"{m[-1] / 60:.1f} ± {sd[-1] / 60:.1f}" if steps else "n/a")
        last = curves(recs, METRICS[0])[0]
        n_done = sum(r.get("complete", False) for r in recs)
        seeds = f"{len(recs)}" + ("" if n_done == len(recs) else f" ({n_done} complete)")
        rows.append(f"| {_label(algo)} | {seeds} | {last[-1] if last else 0} | "
                    + " | ".join(cells) + " |")  # fmt: skip
    text = "\n".join(rows) + "\n"
    atomic_write_text(Path(path) if path else Path(out) / "compare.md", text)
    return text
