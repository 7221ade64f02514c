"""Learning experiment (issue: LGTC-IPPO training that learns): LGTC-IPPO and IPPO at the same
budget of environment steps, over several seeds, on the default task, with the centralized
expert as the reference.

Runs are trained in parallel worker processes (one torch thread each) through
``lgtc experiment compare`` (periodic fixed-seed evaluations, one JSON per run, resumable).
Writes ``<out>/runs/*.json``, ``<out>/compare.png`` (mean and std over seeds), ``<out>/compare.md``
and ``<summary>`` (default ``docs/results/learning.json``) with ``lgtc_ippo_over_expert``,
``ippo_over_expert`` (final demand satisfied as a fraction of the expert's, mean over seeds)
and ``train_minutes``. The last printed line is that JSON object.

    python benchmarks/learning.py --seeds 3 --total-steps 400000 --workers 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

ALGOS = ("lgtc-ippo", "ippo")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--total-steps", type=int, default=400_000)
    ap.add_argument("--eval-every", type=int, default=49_152)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--eval-seed", type=int, default=100_000)
    ap.add_argument("--lr", type=float, default=2e-4, help="Adam learning rate (Table I: 2e-4)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="docs/results/learning_runs")
    ap.add_argument("--summary", default="docs/results/learning.json")
    a = ap.parse_args()

    import torch

    from lgtc.algos import PPOConfig, RunConfig
    from lgtc.eval.experiments.compare import CompareArgs, run_compare

    t0 = time.perf_counter()
    args = CompareArgs(
        algos=ALGOS, seeds=a.seeds, run=RunConfig(total_steps=a.total_steps),
        eval_every=a.eval_every, eval_episodes=a.eval_episodes, ppo=PPOConfig(lr=a.lr),
        threads=1, eval_seed=a.eval_seed, workers=a.workers,
    )  # fmt: skip
    run_compare(args, a.out)

    from lgtc.checkpoint import atomic_write_text
    from lgtc.control.expert import Expert
    from lgtc.env import EnvConfig
    from lgtc.eval.experiments.compare import compare_table, load_runs, plot_compare
    from lgtc.eval.rollout import run_episodes

    torch.set_num_threads(1)
    cfg = EnvConfig()
    expert = run_episodes(cfg, Expert(cfg), a.eval_episodes, a.eval_seed, 25)
    runs = load_runs(a.out)
    summary: dict = {"expert_demand_satisfied": expert["demand_satisfied"],
                     "expert_return_per_agent": expert["return_per_agent"],
                     "total_steps": a.total_steps, "seeds": a.seeds, "lr": a.lr}  # fmt: skip
    minutes = []
    for algo in ALGOS:
        finals = [r["evals"][-1] for r in runs.get(algo, [])]
        sat = [f["demand_satisfied"] for f in finals]
        key = algo.replace("-", "_")
        summary[f"{key}_demand_satisfied"] = statistics.fmean(sat)
        summary[f"{key}_demand_satisfied_std"] = statistics.pstdev(sat)
        summary[f"{key}_return_per_agent"] = statistics.fmean(f["return_per_agent"] for f in finals)
        summary[f"{key}_over_expert"] = statistics.fmean(
            s / expert["demand_satisfied"] for s in sat
        )
        summary[f"{key}_train_minutes"] = statistics.fmean(f["wall_s"] / 60 for f in finals)
        minutes += [f["wall_s"] / 60 for f in finals]
    summary["train_minutes"] = statistics.fmean(minutes)
    summary["experiment_minutes"] = (time.perf_counter() - t0) / 60
    plot_compare(a.out)
    print(compare_table(a.out))
    atomic_write_text(a.summary, json.dumps(summary, indent=1))
    Path(a.summary).parent.mkdir(parents=True, exist_ok=True)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
