"""Learning benchmark: does the decentralized policy do the job, and in how many CPU-minutes?

Trains, over ``--seeds`` seeds on the default task (N = 10, M = 4), one torch thread per run,
``--workers`` runs at once:

- ``lgtc-ippo``: LGTC-IPPO in pure RL (``TrainConfig()``, docs/experiments/recipes.md);
- ``guided``: the same, taught by the centralized expert while the imitation weight decays
  (the recipe ``guided``: ``--teacher expert``); its final policies are also run zero-shot at
  ``N = 40`` and at ``M = 10`` (``lgtc experiment scaling``, 10 trials, beside the expert) and
  in the discharging scenario (``lgtc experiment discharge``: the reallocation time);
- ``ippo``: the consensus-free network with the same encoder and recipe (does the consensus
  state help?);
- ``paper``: LGTC-IPPO with the paper's literal network and Table I's settings
  (preset ``paper``), for ``--paper-steps`` steps (about the same CPU time).

Every run's deterministic policy is evaluated before training and every ``--eval-every`` steps
on the same 50 seeded episodes (``lgtc experiment compare``'s machinery); the expert and the
greedy heuristic are run on those episodes too, and the final LGTC-IPPO policies once more
behind the decentralized CBF safety filter. Writes ``<out>/runs/*.json`` (one record per
run), ``<out>/learning.png`` (curves with the expert and the heuristic as reference lines)
and ``--summary`` (default ``docs/results/learning.json``); the last printed line is that
JSON object. Ratios ``*_over_expert`` are final demand satisfied over the expert's (mean over
seeds), ``*_collisions_over_heuristic`` their colliding pair-steps per episode over the
heuristic's; ``train_minutes`` is the mean wall time of the LGTC-IPPO runs (one core each) and
``train_cpu_minutes`` their mean CPU time; ``guided_*`` are the same figures of the guided
runs, ``n40_over_expert`` / ``m10_over_expert`` their zero-shot demand satisfied over the
expert's at that size, ``reallocation_s`` their mean reallocation time after the drain (over
the seeds that re-cover; ``reallocation_recovered`` says how many did). Runs whose record is
complete in ``<out>/runs`` with the same settings are not trained again (``lgtc experiment
compare``'s reuse rule).

    python benchmarks/learning.py --seeds 3 --workers 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

METHODS = ("lgtc-ippo", "guided", "ippo", "paper")


def _base(method: str):
    """The base config of each method: ``TrainConfig()`` (pure RL) for lgtc-ippo and ippo, the
    ``guided`` recipe (its flags: docs/experiments/recipes.md) and the preset ``paper``."""
    from lgtc.algos.config import PPOConfig, RunConfig, TrainConfig
    from lgtc.algos.presets import preset

    if method == "paper":
        return preset("paper")
    if method == "guided":
        ppo = PPOConfig(imitation_target="both", imitation_steps=921_600)
        return TrainConfig(teacher="expert", run=RunConfig(total_steps=921_600), ppo=ppo)
    return TrainConfig()


def _args(method: str, steps: int, eval_every: int, episodes: int, eval_seed: int):
    """The comparison arguments of one method (its network, run length and PPO settings)."""
    from lgtc.experiments.compare import CompareArgs

    base = _base(method)
    algo = "ippo" if method == "ippo" else "lgtc-ippo"
    return algo, base.teacher, CompareArgs(
        algos=(algo,), eval_every=eval_every, eval_episodes=episodes, eval_seed=eval_seed,
        env=base.env, model=base.model, run=replace(base.run, total_steps=steps), ppo=base.ppo,
        threads=1,
    )  # fmt: skip


def _job(method: str, seed: int, steps: int, a: argparse.Namespace) -> str:
    from lgtc.experiments.compare import train_with_evals
    from lgtc.threads import set_threads

    set_threads(1)
    algo, teacher, args = _args(method, steps, a.eval_every, a.episodes, a.eval_seed)
    out = Path(a.out)
    cfg = replace(
        args.train_config(algo, seed, out / "train" / f"{method}_s{seed}"), teacher=teacher
    )
    train_with_evals(cfg, args, out / "runs" / f"{method}_s{seed}.json")
    return f"{method} seed {seed}"


def _filtered(run_dir: Path, episodes: int, seed: int) -> dict:
    """The final policy of a run behind the CBF safety filter, on the evaluation episodes."""
    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
    from lgtc.eval.policy import policy_from_checkpoint
    from lgtc.eval.rollout import run_episodes

    policy, cfg = policy_from_checkpoint(run_dir)
    safe = SafePolicy(policy, CBFFilter(CBFConfig.from_env(cfg.env)))
    return run_episodes(cfg.env, safe, episodes, seed, 25)


def _beyond(run_dir: Path) -> dict:
    """Zero-shot sizes and the discharging scenario of one final policy, beside the expert."""
    from lgtc.experiments.discharge import DischargeArgs, run_discharge
    from lgtc.experiments.scaling import ScalingArgs, run_scaling

    sc = run_scaling(str(run_dir), ScalingArgs(agents=(40,), consumers=(10,)), verbose=False)
    out: dict = {}
    for key, sweep in (("n40", "agents"), ("m10", "consumers")):
        rows = sc["sweeps"][sweep]["methods"]
        pol = next(v for k, v in rows.items() if k != "expert")[0]
        out[key] = pol["demand_satisfied"]
        out[f"{key}_expert"] = rows["expert"][0]["demand_satisfied"]
        out[f"{key}_collisions"] = pol["collisions"]
    dis = run_discharge(str(run_dir), DischargeArgs(), verbose=False)["runs"]
    pol = next(v for k, v in dis.items() if k != "expert")
    out["reallocation_s"] = pol["reallocation_time_s"]
    out["expert_reallocation_s"] = dis["expert"]["reallocation_time_s"]
    out["discharge_demand_satisfied"] = pol["demand_satisfied"]
    return out


def _plot(records: dict[str, list[dict]], refs: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {
        "lgtc-ippo": "LGTC-IPPO",
        "ippo": "IPPO (same encoder)",
        "paper": "paper network, Table I",
        "guided": "LGTC-IPPO, expert-guided",
    }
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, key, title in zip(
        axes,
        ("demand_satisfied", "return_per_agent", "collisions"),
        ("demand satisfied", "return per agent", "colliding pair-steps per episode"),
    ):
        for method, recs in records.items():
            n = min(len(r["evals"]) for r in recs)
            xs = [statistics.fmean(r["evals"][i]["wall_s"] / 60 for r in recs) for i in range(n)]
            ys = [[r["evals"][i][key] for r in recs] for i in range(n)]
            mu = [statistics.fmean(y) for y in ys]
            sd = [statistics.pstdev(y) for y in ys]
            ax.plot(xs, mu, marker="o", ms=3, label=labels[method])
            ax.fill_between(
                xs, [m - s for m, s in zip(mu, sd)], [m + s for m, s in zip(mu, sd)], alpha=0.2
            )
        for name, ls in (("expert", "--"), ("heuristic", ":")):
            ax.axhline(
                refs[name][key], color="k", ls=ls, lw=1, label=f"{name} ({refs[name][key]:.3g})"
            )
        ax.set_title(title)
        ax.set_xlabel("training time (min, one core)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"mean over {len(next(iter(records.values())))} seeds; shading: ± one std over seeds; "
                 "deterministic policy on 50 fixed episodes")  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=921_600, help="budget of lgtc-ippo, guided, ippo")
    ap.add_argument("--paper-steps", type=int, default=294_912, help="budget of the paper preset")
    ap.add_argument("--eval-every", type=int, default=49_152)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--eval-seed", type=int, default=100_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--first", default="paper", help="the method whose runs start first")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--out", default="docs/results/learning_runs")
    ap.add_argument("--summary", default="docs/results/learning.json")
    a = ap.parse_args()
    methods = [m for m in a.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(f"--methods: {bad} are not among {METHODS}")

    import multiprocessing

    from lgtc.checkpoint import atomic_write_text
    from lgtc.control.expert import Expert
    from lgtc.control.heuristic import NearestDemandHeuristic
    from lgtc.env import EnvConfig
    from lgtc.eval.rollout import run_episodes
    from lgtc.threads import set_threads

    t0 = time.perf_counter()
    jobs = [
        (m, s, a.paper_steps if m == "paper" else a.steps) for m in methods for s in range(a.seeds)
    ]
    jobs.sort(key=lambda j: METHODS.index(j[0]) + (-10 if j[0] == a.first else 0))
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=a.workers, mp_context=ctx) as pool:
        for fut in as_completed([pool.submit(_job, *j, a) for j in jobs]):
            print(
                f"[learning] finished {fut.result()} ({(time.perf_counter() - t0) / 60:.1f} min)",
                flush=True,
            )

    set_threads(1)
    env = EnvConfig()
    refs = {
        "expert": run_episodes(env, Expert(env), a.episodes, a.eval_seed, 25),
        "heuristic": run_episodes(env, NearestDemandHeuristic(env), a.episodes, a.eval_seed, 25),
    }
    records = {
        m: [json.loads(Path(a.out, "runs", f"{m}_s{s}.json").read_text()) for s in range(a.seeds)]
        for m in methods
    }
    ex = refs["expert"]
    summary: dict = {
        "expert_demand_satisfied": ex["demand_satisfied"], "expert_return": ex["return_per_agent"],
        "heuristic_demand_satisfied": refs["heuristic"]["demand_satisfied"],
        "heuristic_return": refs["heuristic"]["return_per_agent"],
        "heuristic_over_expert": refs["heuristic"]["demand_satisfied"] / ex["demand_satisfied"],
        "heuristic_collisions_per_episode": refs["heuristic"]["collisions"],
        "expert_collisions_per_episode": ex["collisions"],
        "seeds": a.seeds, "episodes": a.episodes, "eval_seed": a.eval_seed,
    }  # fmt: skip
    for m, recs in records.items():
        key = m.replace("-", "_") if m != "paper" else "paper_variant"
        fin = [r["evals"][-1] for r in recs]
        sat = [f["demand_satisfied"] for f in fin]
        summary[f"{key}_over_expert"] = statistics.fmean(sat) / ex["demand_satisfied"]
        summary[f"{key}_demand_satisfied"] = statistics.fmean(sat)
        summary[f"{key}_demand_satisfied_std"] = statistics.pstdev(sat)
        summary[f"{key}_return"] = statistics.fmean(f["return_per_agent"] for f in fin)
        summary[f"{key}_collisions_per_episode"] = statistics.fmean(f["collisions"] for f in fin)
        summary[f"{key}_collisions_over_heuristic"] = (
            summary[f"{key}_collisions_per_episode"] / refs["heuristic"]["collisions"]
        )
        summary[f"{key}_train_minutes"] = statistics.fmean(f["wall_s"] / 60 for f in fin)
        summary[f"{key}_train_cpu_minutes"] = statistics.fmean(f["cpu_s"] / 60 for f in fin)
        summary[f"{key}_env_steps"] = fin[0]["env_steps"]
    if "lgtc-ippo" in records:
        summary["train_minutes"] = summary["lgtc_ippo_train_minutes"]
        summary["train_cpu_minutes"] = summary["lgtc_ippo_train_cpu_minutes"]
        summary["collisions_per_episode"] = summary["lgtc_ippo_collisions_per_episode"]
        cbf = [
            _filtered(Path(a.out, "train", f"lgtc-ippo_s{s}"), a.episodes, a.eval_seed)
            for s in range(a.seeds)
        ]
        summary["cbf_demand_satisfied"] = statistics.fmean(r["demand_satisfied"] for r in cbf)
        summary["cbf_collisions_per_episode"] = statistics.fmean(r["collisions"] for r in cbf)
        summary["cbf_return"] = statistics.fmean(r["return_per_agent"] for r in cbf)
        summary["cbf_over_unfiltered"] = (
            summary["cbf_demand_satisfied"] / summary["lgtc_ippo_demand_satisfied"]
        )
    if "guided" in records:
        beyond = [_beyond(Path(a.out, "train", f"guided_s{s}")) for s in range(a.seeds)]
        for key in ("n40", "m10"):
            summary[f"{key}_demand_satisfied"] = statistics.fmean(b[key] for b in beyond)
            summary[f"{key}_expert_demand_satisfied"] = beyond[0][f"{key}_expert"]
            summary[f"{key}_over_expert"] = (
                summary[f"{key}_demand_satisfied"] / summary[f"{key}_expert_demand_satisfied"]
            )
            summary[f"{key}_collisions_per_episode"] = statistics.fmean(
                b[f"{key}_collisions"] for b in beyond
            )
        times = [b["reallocation_s"] for b in beyond]
        got = [t for t in times if t is not None]
        summary["reallocation_s_per_seed"] = times
        summary["reallocation_recovered"] = f"{len(got)} of {len(times)}"
        summary["reallocation_s"] = statistics.fmean(got) if got else None
        summary["expert_reallocation_s"] = beyond[0]["expert_reallocation_s"]
        summary["discharge_demand_satisfied"] = statistics.fmean(
            b["discharge_demand_satisfied"] for b in beyond
        )
    summary["experiment_minutes"] = (time.perf_counter() - t0) / 60
    _plot(records, refs, Path(a.out) / "learning.png")
    Path(a.summary).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.summary, json.dumps(summary, indent=1))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
