"""One command for the paper's evaluation (docs/semantics.md §7): scaling, clustering, discharging,
the adaptation suite (docs/design.md, "Events and the adaptation suite"), and the learning
comparison if its results exist; then a
single Markdown report.

Layout of ``out``: ``scaling/``, ``clustering/``, ``discharge/``, ``adapt/`` (each
``results.json`` and its PNGs; ``adapt.json`` the suite's summary), ``compare/`` (figures of ``lgtc.experiments.compare`` when available), ``reproduce.json``
(budget, timings, notes) and ``report.md``. ``write_report`` rebuilds the report from these
JSON files alone.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tyro.conf import Positional

from lgtc.experiments.adapt import AdaptArgs
from lgtc.experiments.common import read_json, write_json
from lgtc.threads import set_threads


@dataclass(frozen=True)
class Budget:
    """How much of each experiment to run."""

    agents: tuple[int, ...]
    """N of the scaling sweep at M = 4."""
    consumers: tuple[int, ...]
    """M of the scaling sweep at N = 10."""
    trials: int
    """Episodes per size and method."""
    duration_s: float = 95.0
    """Length of the discharging episode (s)."""
    drain_time_s: float = 50.0
    """Time of the drain in the discharging episode (s)."""
    compare_seeds: int = 4
    """Seeds per method of the learning comparison (Fig. 4)."""
    compare_steps: int = 1_000_000
    """Environment steps per run of the learning comparison."""
    compare_eval_every: int = 49_152
    """Environment steps between the comparison's evaluations."""
    compare_eval_episodes: int = 50
    """Evaluation episodes of the comparison."""
    adapt: AdaptArgs = field(default_factory=AdaptArgs)
    """The adaptation suite (``lgtc experiment adapt``): events per scenario, episode lengths."""

    def __post_init__(self) -> None:
        if not isinstance(self.trials, int) or self.trials < 1:
            raise ValueError(
                f"Budget.trials={self.trials!r} is invalid: accepted values are integers >= 1"
            )
        for name in ("agents", "consumers"):
            v = getattr(self, name)
            if not v or not all(isinstance(x, int) and x >= 1 for x in v):
                raise ValueError(
                    f"Budget.{name}={v!r} is invalid: accepted values are non-empty tuples of integers >= 1"
                )
        if not 0 < self.drain_time_s < self.duration_s:
            raise ValueError(
                f"Budget.drain_time_s={self.drain_time_s!r} is invalid: accepted values are in "
                f"(0, duration_s={self.duration_s})"
            )


#: The paper's budget (§IV: 10 trials per size; N from 5 to 50, M from 2 to 10; §V: 50 s drain).
FULL = Budget(
    agents=(5, 10, 20, 30, 40, 50), consumers=(2, 4, 6, 8, 10), trials=10, duration_s=95.0
)
#: A budget that finishes well within 30 minutes on 2 CPU cores.
QUICK = Budget(
    agents=(5, 10, 20, 30, 50), consumers=(2, 4, 6, 10), trials=3, duration_s=95.0,
    compare_seeds=2, compare_steps=24_576, compare_eval_every=12_288, compare_eval_episodes=10,
    adapt=AdaptArgs(episodes=20, batch_size=20),
)  # fmt: skip


def _compare(budget: Budget, compare_dir: str | Path, out: Path, train: bool) -> dict:
    """Train (or reuse) the learning comparison at the budget's size, then draw it."""
    if train:
        from lgtc.algos import RunConfig
        from lgtc.experiments.compare import CompareArgs, run_compare

        args = CompareArgs(
            seeds=budget.compare_seeds, run=RunConfig(total_steps=budget.compare_steps),
            eval_every=budget.compare_eval_every, eval_episodes=budget.compare_eval_episodes,
            threads=max(1, torch.get_num_threads()),
        )  # fmt: skip
        run_compare(args, compare_dir)
    return run_compare_plots(compare_dir, out)


def run_compare_plots(compare_dir: str | Path, out: str | Path) -> dict:
    """Redraw the learning comparison (paper Fig. 4) from ``compare_dir`` (the folder of
    ``lgtc experiment compare``: ``runs/*.json``) with ``plot_compare(folder, png)`` and
    ``compare_table(folder, md)`` of ``lgtc.experiments.compare``, into ``out``. Returns ``{"status", "note",
    "figures", "table"}``; never raises (a missing folder, or a failure, becomes a
    note)."""
    folder, out = Path(compare_dir), Path(out)
    res: dict = {"status": "missing", "note": "", "figures": [], "table": None}
    if not folder.is_dir() or not any(folder.rglob("*.json")):
        return {**res, "note": f"no compare results (JSON) under {folder}"}
    from lgtc.experiments.compare import compare_table, plot_compare

    try:
        fig = plot_compare(str(folder), str(out / "compare.png"))
        text = compare_table(str(folder), str(out / "compare.md"))
    except Exception as e:  # a broken comparison must not lose the other experiments
        return {**res, "status": "error", "note": f"the comparison's figures failed: {type(e).__name__}: {e}"}  # fmt: skip
    return {"status": "ok", "note": f"drawn from {folder}", "figures": [str(fig)], "table": text}


def reproduce_command(
    checkpoint: Positional[str],
    quick: bool = False,
    out: str = "docs/report",
    seed: int = 0,
    compare_dir: str = "docs/results/compare",
    threads: int = 0,
    compare: bool = True,
) -> Path:
    """Run the paper's evaluation for a checkpoint and write one Markdown report.

    Runs the scaling sweep against the expert (Fig. 5), the reward / state clustering episode
    (Fig. 3) and the discharging scenario (Figs. 6-7), includes the learning comparison
    (Fig. 4) when ``compare_dir`` holds results, and writes
    ``out/report.md`` with every figure (relative links) and table, each captioned with the
    paper's corresponding result. Returns the report's path.

    Args:
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory.
        quick: a smaller budget (3 trials, fewer sizes): minutes on 2 CPU cores.
            Default: the paper's budget (10 trials per size).
        out: output folder.
        seed: seed of every experiment.
        compare_dir: folder of ``lgtc experiment compare``'s per-run JSON.
        threads: torch threads (0: leave torch's default).
        compare: run (or extend) the learning comparison of all five methods in
            ``compare_dir`` at the budget's size first; runs already complete are reused.
            ``--no-compare`` only draws what ``compare_dir`` holds.
    """
    if threads:
        set_threads(threads)
    budget = QUICK if quick else FULL
    return run_reproduce(checkpoint, budget, out, seed, compare_dir, quick, compare)


def run_reproduce(
    checkpoint: str,
    budget: Budget,
    out: str | Path = "docs/report",
    seed: int = 0,
    compare_dir: str | Path = "docs/results/compare",
    quick: bool = False,
    train_compare: bool = False,
) -> Path:
    """``reproduce_command`` with an explicit :class:`Budget`; returns the report's path."""
    from lgtc.experiments.adapt import adapt_command
    from lgtc.experiments.clustering import ClusteringArgs, clustering_command
    from lgtc.experiments.discharge import DischargeArgs, discharge_command
    from lgtc.experiments.scaling import ScalingArgs, scaling_command

    root = Path(out)
    scaling = ScalingArgs(agents=budget.agents, consumers=budget.consumers, trials=budget.trials,
                          seed=seed)  # fmt: skip
    discharge = DischargeArgs(seed=seed, drain_time_s=budget.drain_time_s,
                              duration_s=budget.duration_s)  # fmt: skip
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    steps = (
        ("scaling", lambda: scaling_command(checkpoint, scaling, out=str(root / "scaling"))),
        ("clustering", lambda: clustering_command(checkpoint, ClusteringArgs(seed=seed),
                                                  out=str(root / "clustering"))),
        ("discharge", lambda: discharge_command(checkpoint, discharge, out=str(root / "discharge"))),
        ("adapt", lambda: adapt_command((checkpoint,), budget.adapt, out=str(root / "adapt"),
                                        summary=str(root / "adapt.json"))),
        ("compare", lambda: _compare(budget, compare_dir, root / "compare", train_compare)),
    )  # fmt: skip
    compare: dict = {}
    for name, fn in steps:
        t1 = time.perf_counter()
        print(f"[reproduce] {name} ...", flush=True)
        res = fn()
        if name == "compare":
            compare = res
            print(f"[reproduce] compare: {res['status']}: {res['note']}")
        timings[name] = time.perf_counter() - t1
    timings["total"] = time.perf_counter() - t0
    meta = {
        "experiment": "reproduce",
        "checkpoint": str(checkpoint),
        "quick": quick,
        "budget": asdict(budget),
        "seed": seed,
        "threads": torch.get_num_threads(),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "wall_s": timings,
        "compare_dir": str(compare_dir),
        "compare": compare,
    }
    write_json(root / "reproduce.json", meta)
    path = write_report(root)
    print(f"[reproduce] wrote {path} in {timings['total'] / 60:.1f} min")
    return path


def report_command(out: Positional[str] = "docs/report", compare_dir: str | None = None) -> Path:
    """Rebuild ``out/report.md`` from the JSON results already in ``out`` (no rerun).

    Args:
        out: the report folder (``lgtc reproduce``'s ``out``).
        compare_dir: if given, first redraw the learning comparison (Fig. 4) into
            ``out/compare`` from this ``lgtc experiment compare`` folder and record it in
            ``out/reproduce.json`` (e.g. after a longer comparison than the reproduce budget's).
    """
    root = Path(out)
    if compare_dir is not None:
        meta_path = root / "reproduce.json"
        if not meta_path.is_file():
            raise ValueError(f"compare_dir needs {meta_path} (run lgtc reproduce first)")
        res = run_compare_plots(compare_dir, root / "compare")
        if res["status"] != "ok":
            raise ValueError(f"compare_dir={compare_dir!r}: {res['note']}")
        meta = read_json(meta_path)
        write_json(meta_path, {**meta, "compare_dir": str(compare_dir), "compare": res})
    return write_report(root)


def write_report(root: str | Path) -> Path:
    """Write ``root/report.md`` from ``root/{reproduce,scaling,clustering,discharge}`` JSON;
    sections whose JSON is missing say so."""
    from lgtc.experiments.report import render_report

    root = Path(root)
    data = {}
    for name in ("reproduce", "scaling", "clustering", "discharge"):
        p = root / ("reproduce.json" if name == "reproduce" else f"{name}/results.json")
        data[name] = read_json(p) if p.is_file() else None
    text = render_report(data, root) + _adapt_section(root)
    from lgtc.checkpoint import atomic_write_text

    atomic_write_text(root / "report.md", text)
    return root / "report.md"


def _adapt_section(root: Path) -> str:
    """The report's section of the adaptation suite (its table and figure), or a note."""
    table = root / "adapt" / "table.md"
    head = "\n## Adaptation: one event per episode (the paper's Figs. 6-7 claim)\n\n"
    if not table.is_file():
        return head + "Not included: no adaptation results (`adapt/table.md`).\n"
    return (
        head + "Re-cover rate: the share of events after which every consumer that the expert "
        "re-covers is covered again for 1 s; times in seconds after the event (never: not "
        "re-covered within the episode); `lgtc.experiments.adapt`.\n\n"
        + table.read_text()
        + "\n![re-cover times](adapt/recover_times.png)\n"
    )


def replot_command(results: Positional[str], out: str | None = None) -> list[Path]:
    """Redraw an experiment's figures from its ``results.json`` alone (scaling, clustering,
    discharge or adapt, read from the file's ``"experiment"`` field) into ``out`` (default: the
    JSON's folder)."""
    from lgtc.experiments.adapt_report import plot_adapt
    from lgtc.experiments.clustering import plot_clustering
    from lgtc.experiments.discharge_plots import plot_discharge
    from lgtc.experiments.scaling import plot_scaling

    plotters = {"scaling": plot_scaling, "clustering": plot_clustering,
                "discharge": plot_discharge, "adapt": plot_adapt}  # fmt: skip
    kind = read_json(results).get("experiment")
    if kind not in plotters:
        raise ValueError(
            f"{results} holds experiment={kind!r}: accepted values are {sorted(plotters)}"
        )
    files = plotters[kind](results, out)
    for f in files:
        print(f"wrote {f}")
    return files
