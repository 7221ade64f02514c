"""``lgtc experiment adapt-seeds``: the adaptation suite's targets over seeds, from summaries
of ``lgtc experiment adapt`` (docs/experiments, the adaptation page).

Groups the summary's methods by recipe (the label without its ``-s<seed>`` suffix), and per
recipe and scenario gives the mean and the worst seed of the re-cover rate, the median
re-cover time and the demand after the event over the expert's, and whether the targets hold
(re-cover rate >= 0.95 and median <= 3 s in every scenario, demand after >= 0.9 of the
expert's in every scenario; every seed counted). Writes the result under ``"seeds"`` into
``into`` (default: the first summary), atomically.

Several summaries (suite runs on the same episodes: the same ``args``) are merged first; their
expert figures must agree, and a label found in two of them must carry the same figures.
``training LABEL=RUN/progress.csv`` also records a training run's CPU and wall minutes (its
last row's ``cpu_s`` / ``wall_s``) under ``"training"``, against 15 CPU-minutes per seed.
"""

from __future__ import annotations

import csv
import json
import re
import statistics
from collections import defaultdict
from pathlib import Path

from tyro.conf import Positional

from lgtc.checkpoint import atomic_write_text

TARGETS = {"recover_rate": 0.95, "recover_median_s": 3.0, "demand_after_over_expert": 0.9}
TRAIN_CPU_MIN = 15.0


def by_recipe(summary: dict) -> dict:
    """``{recipe: {scenario: {key: {"mean", "worst", "seeds"}}}}`` and the target checks."""
    out: dict = defaultdict(dict)
    for scenario, methods in summary["scenarios"].items():
        groups: dict[str, list[dict]] = defaultdict(list)
        for label, m in methods.items():
            groups[re.sub(r"-s\d+$", "", label)].append(m)
        for recipe, ms in groups.items():
            row = {"seeds": len(ms)}
            for key in ("recover_rate", "recover_served_rate", "demand_after_over_expert"):
                vals = [m[key] for m in ms if m.get(key) is not None]
                if vals:
                    row[key] = {"mean": statistics.fmean(vals), "worst": min(vals)}
            med = [m["recover_median_s"] for m in ms]  # None: never (rate below 0.5)
            row["recover_median_s"] = {
                "worst": None if any(v is None for v in med) else max(med),
                "never_seeds": sum(v is None for v in med),
            }
            out[recipe][scenario] = row
    for scenarios in out.values():
        rows = list(scenarios.values())
        scenarios["targets"] = {
            "recover_rate_ge_0.95": all(r["recover_rate"]["worst"] >= 0.95 for r in rows),
            "median_le_3s": all(
                r["recover_median_s"]["worst"] is not None and r["recover_median_s"]["worst"] <= 3.0
                for r in rows
            ),
            "demand_after_ge_0.9": all(r["demand_after_over_expert"]["worst"] >= 0.9 for r in rows),
        }
    return dict(out)


def _figures(m: dict) -> dict:
    """A method's results without its timings (``wall_s``, ``cpu_s``: they vary run to run)."""
    return {k: v for k, v in m.items() if k not in ("wall_s", "cpu_s")}


def merge(summaries: list[dict]) -> dict:
    """One summary with every method of ``summaries`` (suite runs with the same ``args``)."""
    first = summaries[0]
    out = {"scenarios": {k: dict(v) for k, v in first["scenarios"].items()}}
    for s in summaries[1:]:
        if s["args"] != first["args"]:
            raise ValueError(f"summaries ran different suites: {s['args']} != {first['args']}")
        for scenario, methods in s["scenarios"].items():
            mine = out["scenarios"][scenario]
            for label, m in methods.items():
                if label in mine and _figures(mine[label]) != _figures(m):
                    raise ValueError(f"{scenario}: {label!r} has two different results")
                mine[label] = m
    return out


def training_run(spec: str) -> tuple[str, dict]:
    """``LABEL=PATH`` of a run's ``progress.csv``: its CPU and wall minutes at the last row."""
    label, sep, path = spec.partition("=")
    if not sep or not label or not path:
        raise ValueError(f"training={spec!r} is invalid: accepted values are LABEL=PATH")
    rows = list(csv.DictReader(Path(path).read_text().splitlines()))
    if not rows:
        raise ValueError(f"training={spec!r}: {path} has no iteration")
    last = rows[-1]
    cpu = float(last["cpu_s"]) / 60
    return label, {
        "source": path, "iterations": int(float(last["iteration"])),
        "env_steps": int(float(last["env_steps"])), "cpu_min": round(cpu, 2),
        "wall_min": round(float(last["wall_s"]) / 60, 2), f"le_{TRAIN_CPU_MIN:g}_cpu_min": cpu <= TRAIN_CPU_MIN,
    }  # fmt: skip


def _print(res: dict, runs: dict) -> None:
    for recipe, scenarios in res.items():
        for scenario, r in scenarios.items():
            if scenario == "targets":
                print(f"{recipe:<28} targets {r}")
                continue
            rr, da = r["recover_rate"], r["demand_after_over_expert"]
            med = r["recover_median_s"]["worst"]
            print(
                f"{recipe:<28} {scenario:<9} seeds {r['seeds']}  re-cover mean {rr['mean']:.2f} "
                f"worst {rr['worst']:.2f}  worst median {'never' if med is None else med}  "
                f"demand after mean {da['mean']:.3f} worst {da['worst']:.3f}"
            )
    for label, r in runs.items():
        print(f"training {label}: {r['cpu_min']:.1f} CPU-min ({r['wall_min']:.1f} wall)")


def adapt_seeds_command(
    summaries: Positional[tuple[str, ...]],
    into: str | None = None,
    training: tuple[str, ...] = (),
) -> Path:
    """The adaptation suite's targets over seeds (``lgtc experiment adapt`` summaries of the
    same episodes, merged), written under ``"seeds"`` into ``into``. Prints one line per
    recipe and scenario, then the targets per recipe as one JSON object. Returns ``into``.

    Args:
        summaries: summary JSON files of ``lgtc experiment adapt`` (its ``--summary``).
        into: the JSON file the result is written into (its other keys kept); default: the
            first summary.
        training: ``LABEL=RUN/progress.csv`` of training runs whose CPU and wall minutes
            are recorded under ``"training"``.
    """
    if not summaries:
        raise ValueError("summaries is empty: accepted values are one or more summary JSON files")
    runs = dict(training_run(t) for t in training)
    res = by_recipe(merge([json.loads(Path(f).read_text()) for f in summaries]))
    _print(res, runs)
    path = Path(into or summaries[0])
    doc = json.loads(path.read_text()) if path.exists() else {}
    source = summaries[0] if len(summaries) == 1 else list(summaries)
    doc["seeds"] = {"source": source, "targets": TARGETS, "recipes": res}
    if runs:
        doc["training"] = {"target_cpu_min": TRAIN_CPU_MIN, "runs": runs}
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    print(json.dumps({k: v["targets"] for k, v in res.items()}))
    return path
