"""``lgtc experiment compare``: learning curves of every method over seeds (paper Fig. 4).

Each (algorithm, seed) run trains on one task and, before training and every ``eval_every``
environment steps, evaluates its deterministic policy on the same fixed-seed episodes
(``lgtc.eval.rollout.run_episodes``), through the runner's ``on_iteration`` hook: the run is
the ordinary ``train`` run, observed between iterations. Layout of ``out``::

    runs/<algo>_s<seed>.json   per-evaluation metrics of one run (rewritten atomically)
    train/<algo>_s<seed>/      the run directory (checkpoints, progress.csv)
    reference.json             the expert and the heuristic on the same evaluation episodes
    compare.png                Fig. 4: mean (line) and ± one std over seeds (shading) of the
                               return, demand satisfied and collisions, with the expert and
                               the heuristic as reference lines
    compare.md                 final mean ± std per method

A killed comparison resumes: complete runs are skipped, an incomplete one continues from its
latest checkpoint (``train --resume``), keeping the evaluations made up to it (the later ones
are made again, identically: a resumed run is bit-identical to an uninterrupted one). A
larger ``--run.total-steps`` extends finished runs (``train --resume --extend-to``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import tyro

from lgtc.checkpoint import atomic_write_text
from lgtc.experiments.compare_args import CompareArgs, compare_base
from lgtc.experiments.compare_plots import compare_table, curves, load_runs, plot_compare
from lgtc.experiments.compare_runs import (
    FORMAT,
    METRICS,
    eval_points,
    evaluate,
    record_header,
    run_job,
    same_settings,
    train_with_evals,
    write_reference,
)
from lgtc.experiments.jobs import run_jobs
from lgtc.threads import set_threads

__all__ = [
    "FORMAT", "METRICS", "CompareArgs", "compare_base", "compare_command", "compare_command_for",
    "compare_table", "curves", "eval_points", "evaluate", "load_runs", "plot_compare",
    "record_header", "run_compare", "same_settings", "train_with_evals",
]  # fmt: skip


def run_compare(args: CompareArgs, out: str | Path) -> dict[str, list[dict]]:
    """Train every method for every seed (resuming what ``out`` holds), evaluating as they
    train; redraw the figure and the table after each run. Returns ``load_runs(out)``."""
    root = Path(out)
    set_threads(args.threads)
    t0 = time.perf_counter()
    write_reference(args, root)
    jobs = []
    for algo in args.algos:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            name = f"{algo}_s{seed}"
            cfg = args.train_config(algo, seed, root / "train" / name)
            jobs.append((cfg, args, root / "runs" / f"{name}.json"))
    backend = "ray" if args.ray is not None else "serial" if args.workers == 1 else "process"
    if backend != "serial":
        jobs.sort(key=lambda j: -j[0].spec.cost)  # longest first (stable)

    def done(job: tuple, record: dict) -> None:
        cfg, _, path = job
        if backend == "ray":
            atomic_write_text(path, json.dumps(record, indent=1))  # a node's record, here
        if backend != "serial":
            print(f"[compare] finished {cfg.algo} seed {cfg.seed} ({backend}, "
                  f"{(time.perf_counter() - t0) / 60:.1f} min)", flush=True)  # fmt: skip
        plot_compare(root)
        compare_table(root)

    run_jobs(run_job, jobs, backend, args.workers, args.ray, args.threads, on_done=done)
    print(f"[compare] all runs done in {(time.perf_counter() - t0) / 60:.1f} min")
    return load_runs(root)


def compare_command_for(default: CompareArgs, on_parse: Callable[[dict], None] | None = None):
    """The ``experiment compare`` command with ``default`` as the arguments every flag
    overrides (``lgtc experiment compare --preset NAME`` starts from a preset's sections);
    with ``on_parse``, the command only hands it ``{"args": .., "out": ..}``."""

    def compare_command(
        args: Annotated[CompareArgs, tyro.conf.arg(name="")] = default,
        out: str = "docs/results/compare",
        plot_only: bool = False,
    ) -> dict[str, list[dict]] | None:
        """Paper Fig. 4: train every method for every seed on one task, evaluate periodically,
        and draw the learning curves (every field of the arguments is a flag: ``--seeds``,
        ``--run.total-steps``, ``--ppo.lr``, ``--sac.lr``...; ``--preset NAME``, first, makes a
        named recipe the base config of every run; without it the base is ``TrainConfig()``,
        pure RL on the static task). Rerunning resumes. ``--ray
        [ADDRESS]`` runs each (method, seed) as a Ray task.

        Args:
            args: what to train and how to evaluate.
            out: output folder (see the module docstring).
            plot_only: only redraw the figure and the table from ``out/runs/*.json``.
        """
        if on_parse is not None:
            on_parse({"args": args, "out": out})
            return None
        if not plot_only:
            run_compare(args, out)
        fig = plot_compare(out)
        table = compare_table(out)
        print(table + f"[compare] wrote {fig} and {Path(out) / 'compare.md'}")
        return load_runs(out)

    return compare_command


compare_command = compare_command_for(CompareArgs())
