"""``lgtc experiment compare``: learning curves of every method over seeds (paper Fig. 4).

Each (algorithm, seed) run trains on one task and, every ``eval_every`` environment steps
(and before training), evaluates its deterministic policy on the same fixed-seed episodes
(``run_episodes``). Layout of ``out``::

    runs/<algo>_s<seed>.json   per-evaluation metrics of one run (rewritten atomically)
    train/<algo>_s<seed>/      the run directory (checkpoints, progress.csv)
    compare.png                Fig. 4: mean and std over seeds of return and demand satisfied
    compare.md                 final mean ± std per method

Evaluation hooks into training by *segments* [choice]: the run is trained with ``train(cfg)``
up to the first evaluation point, then extended with ``train(resume=run_dir)`` after raising
``total_steps`` in the latest checkpoint's config. ``total_steps`` is only the runner's loop
bound, and a resumed run is bit-identical to an uninterrupted one (tests/algos/
test_checkpoint_resume.py), so the segmented run *is* the uninterrupted run, observed between
updates; the runner (logging, checkpoints, resume) is used as is, not copied, and a killed
comparison resumes: complete runs are skipped, an incomplete one continues from its latest
checkpoint, keeping the evaluations made before it.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import shutil
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

import torch

from lgtc.algos.config import ALGOS, PPOConfig, SACConfig, TrainConfig
from lgtc.checkpoint import CheckpointError, atomic_write_text, resolve_checkpoint
from lgtc.configio import to_dict
from lgtc.env import EnvConfig
from lgtc.models import ModelConfig

ALL_ALGOS = ("lgtc-ippo", "ippo", "momappo", "vdn-sac", "qmix-sac")
LABELS = {
    "lgtc-ippo": "LGTC-IPPO", "ippo": "IPPO", "momappo": "MOMAPPO",
    "vdn-sac": "VDN-SAC", "qmix-sac": "QMIX-SAC",
}  # fmt: skip
FORMAT = "lgtc-compare-run-v1"
METRICS = ("return_per_agent", "demand_satisfied", "collisions")
#: Settings that must match for a stored run to be reused (``total_steps`` may grow).
_KEY = ("algo", "seed", "eval_every", "eval_episodes", "eval_seed", "config")


def eval_policy(tr):
    """The deterministic policy of a trainer: ``v_max tanh(mean)`` for SAC, the clipped
    Gaussian mean (``NetPolicy``) otherwise."""
    from lgtc.eval.policy import NetPolicy

    return NetPolicy(tr.policy, squash=tr.cfg.tanh_squash)


def evaluate(tr, episodes: int, seed: int, batch_size: int) -> dict[str, float]:
    """Mean and std over ``episodes`` fixed-seed episodes of the trainer's task."""
    from lgtc.control.rollout import run_episodes

    r = run_episodes(tr.cfg.env, eval_policy(tr), episodes, seed, batch_size)
    out = {k: r[k] for m in METRICS for k in (m, f"{m}_std")}
    out["eval_s"] = r["wall_s"]
    return out


def _latest_meta(run_dir: Path) -> dict | None:
    try:
        return json.loads((resolve_checkpoint(run_dir) / "meta.json").read_text())
    except (CheckpointError, OSError, ValueError):
        return None


def _extend_budget(run_dir: Path, total_steps: int) -> None:
    """Raise ``total_steps`` in the run's latest checkpoint (and ``config.json``)."""
    ck = resolve_checkpoint(run_dir) / "meta.json"
    meta = json.loads(ck.read_text())
    meta["config"]["ppo"]["total_steps"] = total_steps
    atomic_write_text(ck, json.dumps(meta, indent=1))
    cfg = json.loads((run_dir / "config.json").read_text())
    cfg["ppo"]["total_steps"] = total_steps
    atomic_write_text(run_dir / "config.json", json.dumps(cfg, indent=1))


def _prune_checkpoints(run_dir: Path) -> None:
    """Keep only the latest checkpoint (a SAC checkpoint holds the whole replay buffer)."""
    latest = resolve_checkpoint(run_dir)
    for d in (run_dir / "checkpoints").glob("step_*"):
        if d != latest:
            shutil.rmtree(d, ignore_errors=True)


def _steps_after(total: int, rollout: int) -> int:
    """Environment steps a run with budget ``total`` ends at (whole iterations)."""
    return -(-total // rollout) * rollout


def train_with_evals(
    cfg: TrainConfig, eval_every: int, eval_episodes: int, eval_seed: int, json_path: str | Path,
    eval_batch: int = 25, keep_checkpoints: bool = False,
) -> dict:  # fmt: skip
    """Train ``cfg`` (its ``ppo.total_steps``) with an evaluation before training and after
    every ``eval_every`` steps (and at the end); write the record to ``json_path`` after each
    evaluation. A complete record with the same settings is returned without training."""
    from lgtc.algos.runner import make_trainer, train

    json_path, run_dir = Path(json_path), Path(cfg.run_dir)
    total, rollout = cfg.ppo.total_steps, cfg.ppo.rollout
    full = {
        "format": FORMAT, "algo": cfg.algo, "seed": cfg.seed, "total_steps": total,
        "eval_every": eval_every, "eval_episodes": eval_episodes, "eval_seed": eval_seed,
        "config": to_dict(cfg),
    }  # fmt: skip
    full = json.loads(json.dumps(full))  # tuples -> lists, as read back from the file
    del full["config"]["ppo"]["total_steps"]  # the budget may grow; the rest must match
    evals: list[dict] = []
    if json_path.exists():
        old = json.loads(json_path.read_text())
        diff = [k for k in _KEY if old.get(k) != full[k]]
        if diff:
            raise ValueError(
                f"{json_path} was made with other settings ({', '.join(diff)}): "
                "use another --out or delete it"
            )
        evals = old["evals"]
    meta = _latest_meta(run_dir)
    done_steps = int(meta["env_steps"]) if meta else 0
    evals = [e for e in evals if e["env_steps"] <= done_steps]  # redo what the run lost
    record = {**full, "evals": evals, "complete": False}
    end = _steps_after(total, rollout)
    if evals and evals[-1]["env_steps"] >= end:
        record["complete"] = True
        atomic_write_text(json_path, json.dumps(record, indent=1))
        return record

    def log(tr, wall: float) -> None:
        evals.append({"env_steps": tr.env_steps, "wall_s": wall,
                      **evaluate(tr, eval_episodes, eval_seed, eval_batch)})  # fmt: skip
        record["complete"] = tr.env_steps >= end
        atomic_write_text(json_path, json.dumps(record, indent=1))
        e = evals[-1]
        print(
            f"[compare] {cfg.algo} seed {cfg.seed}: {tr.env_steps} steps, return/agent "
            f"{e['return_per_agent']:.3f}, demand satisfied {e['demand_satisfied']:.3f}, "
            f"train {wall:.0f} s",
            flush=True,
        )

    if not evals:  # the initial policy (the same whether or not the run has started)
        log(make_trainer(cfg), 0.0)
    k = 1
    while True:
        target = min(k * eval_every, total)
        k += 1
        if evals and evals[-1]["env_steps"] >= _steps_after(target, rollout):
            continue
        if _latest_meta(run_dir) is None:
            tr = train(replace(cfg, ppo=replace(cfg.ppo, total_steps=target)))
        else:
            _extend_budget(run_dir, target)
            tr = train(resume=run_dir)
        wall = float((_latest_meta(run_dir) or {}).get("wall_s", 0.0))
        if not keep_checkpoints:
            _prune_checkpoints(run_dir)
        log(tr, wall)
        if target >= total:
            return record


def run_config(
    algo: str, seed: int, total_steps: int, run_dir: str | Path, env: EnvConfig,
    model: ModelConfig, ppo: PPOConfig, sac: SACConfig, threads: int = 1,
) -> TrainConfig:  # fmt: skip
    """The ``TrainConfig`` of one comparison run (no TensorBoard, no progress bar)."""
    return TrainConfig(
        algo=algo, env=env, model=model, ppo=replace(ppo, total_steps=total_steps), sac=sac,
        seed=seed, run_dir=str(run_dir), threads=threads, tensorboard=False, progress=False,
    )  # fmt: skip


#: Relative training time per env step, used to start the longest runs first when runs are
#: spread over worker processes (measured in docs/results/compare: 4.6 min per IPPO run).
_COST = {"vdn-sac": 4.7, "qmix-sac": 5.2, "lgtc-ippo": 1.4, "momappo": 1.1, "ippo": 1.0}


def _run_job(job: tuple) -> str:
    """One comparison run in a worker process (``job`` = ``train_with_evals``' arguments)."""
    cfg = job[0]
    torch.set_num_threads(max(cfg.threads, 1))
    train_with_evals(*job)
    return f"{cfg.algo} seed {cfg.seed}"


# ---------------------------------------------------------------------- figures from JSON
def load_runs(out: str | Path) -> dict[str, list[dict]]:
    """Every run record under ``out/runs``, grouped by algorithm (in ``ALL_ALGOS`` order)."""
    runs: dict[str, list[dict]] = {}
    for p in sorted(Path(out, "runs").glob("*.json")):
        r = json.loads(p.read_text())
        if r.get("format") == FORMAT and r["evals"]:
            runs.setdefault(r["algo"], []).append(r)
    order = {a: i for i, a in enumerate(ALL_ALGOS)}
    return dict(sorted(runs.items(), key=lambda kv: order.get(kv[0], len(order))))


def _mean_std(xs: list[float]) -> tuple[float, float]:
    m = sum(xs) / len(xs)
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


def curves(records: list[dict], metric: str) -> tuple[list[int], list[float], list[float]]:
    """Steps, mean and std over runs of ``metric`` at each evaluation that every run reached."""
    common = set.intersection(*({e["env_steps"] for e in r["evals"]} for r in records))
    steps = sorted(common)
    by = [{e["env_steps"]: e[metric] for e in r["evals"]} for r in records]
    stats = [_mean_std([b[s] for b in by]) for s in steps]
    return steps, [m for m, _ in stats], [s for _, s in stats]


def plot_compare(out: str | Path, path: str | Path | None = None) -> Path:
    """Redraw Fig. 4 from the JSON records only: mean (line) and std (band) over seeds of the
    return per agent, the demand satisfied and the collisions against environment steps."""
    from lgtc.eval.plots import plt, save_figure

    runs = load_runs(out)
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    panels = (("return_per_agent", "episode return per agent"),
              ("demand_satisfied", "fraction of demand met"),
              ("collisions", "colliding pair-steps per episode"))  # fmt: skip
    for ax, (metric, ylabel) in zip(axes, panels):
        for algo, recs in runs.items():
            s, m, sd = curves(recs, metric)
            label = f"{LABELS.get(algo, algo)} ({len(recs)} seeds)"
            (line,) = ax.plot(s, m, label=label)
            ax.fill_between(s, [a - b for a, b in zip(m, sd)], [a + b for a, b in zip(m, sd)],
                            color=line.get_color(), alpha=0.2)  # fmt: skip
        ax.set(xlabel="environment steps (thousands)", ylabel=ylabel)
        ax.xaxis.set_major_formatter(lambda x, _pos: f"{x / 1000:g}")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=max(len(labels), 1), fontsize=8)
    fig.subplots_adjust(bottom=0.22, wspace=0.25)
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
        rows.append(f"| {LABELS.get(algo, algo)} | {seeds} | {last[-1] if last else 0} | "
                    + " | ".join(cells) + " |")  # fmt: skip
    text = "\n".join(rows) + "\n"
    atomic_write_text(Path(path) if path else Path(out) / "compare.md", text)
    return text


# ---------------------------------------------------------------------- command
def compare_command(
    algos: tuple[str, ...] = ALL_ALGOS,
    seeds: int = 4,
    total_steps: int = 1_000_000,
    eval_every: int = 49_152,
    eval_episodes: int = 50,
    out: str = "docs/results/compare",
    env: EnvConfig = EnvConfig(),  # noqa: B008 (frozen)
    model: ModelConfig = ModelConfig(),  # noqa: B008
    ppo: PPOConfig = PPOConfig(),  # noqa: B008
    sac: SACConfig = SACConfig(),  # noqa: B008
    first_seed: int = 0,
    eval_seed: int = 100_000,
    eval_batch: int = 25,
    threads: int = 1,
    workers: int = 1,
    keep_checkpoints: bool = False,
    plot_only: bool = False,
) -> dict[str, list[dict]]:
    """Train every method for every seed on one task, evaluate periodically, and draw Fig. 4.

    Args:
        algos: methods to compare (of lgtc-ippo, ippo, momappo, vdn-sac, qmix-sac).
        seeds: runs per method (seeds ``first_seed .. first_seed + seeds - 1``).
        total_steps: training budget of each run in environment transitions.
        eval_every: environment steps between evaluations (rounded up to whole iterations,
            ``ppo.rollout`` transitions each).
        eval_episodes: evaluation episodes (deterministic policy, the same seeded episodes for
            every method and evaluation).
        out: output folder (see the module docstring); rerunning resumes.
        env: the task (default: N=10, M=4, 2 kinds per consumer).
        model: network architecture (the variant is set per method).
        ppo: PPO hyper-parameters (``total_steps`` is overridden; ``num_envs`` and
            ``rollout`` also set the SAC runs' environments and iteration size).
        sac: SAC hyper-parameters.
        first_seed: seed of the first run of each method.
        eval_seed: seed of the evaluation episodes.
        eval_batch: environments stepped together during evaluation.
        threads: torch threads per run.
        workers: runs trained at once, each in its own process (``threads`` threads each);
            with more than one, the costliest runs (SAC) start first. A run's result does not
            depend on ``workers``: each run is seeded on its own.
        keep_checkpoints: keep every segment's checkpoint (default: only the latest).
        plot_only: only redraw the figure and the table from ``out/runs/*.json``.
    """
    bad = [a for a in algos if a not in ALGOS]
    if bad:
        raise ValueError(f"algos {bad} are invalid: accepted values are {ALGOS}")
    for name, v in (("seeds", seeds), ("total_steps", total_steps), ("eval_every", eval_every),
                    ("eval_episodes", eval_episodes)):  # fmt: skip
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"{name}={v!r} is invalid: accepted values are integers >= 1")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers={workers!r} is invalid: accepted values are integers >= 1")
    root = Path(out)
    if not plot_only:
        torch.set_num_threads(max(threads, 1))
        t0 = time.perf_counter()
        jobs = []
        for algo in algos:
            for seed in range(first_seed, first_seed + seeds):
                name = f"{algo}_s{seed}"
                cfg = run_config(algo, seed, total_steps, root / "train" / name, env, model,
                                 ppo, sac, threads)  # fmt: skip
                jobs.append((cfg, eval_every, eval_episodes, eval_seed,
                             root / "runs" / f"{name}.json", eval_batch, keep_checkpoints))  # fmt: skip
        if workers == 1:
            for job in jobs:
                train_with_evals(*job)
                plot_compare(root)
                compare_table(root)
        else:
            jobs.sort(key=lambda j: -_COST.get(j[0].algo, 1.0))  # longest first (stable)
            ctx = multiprocessing.get_context("spawn")  # no forked torch thread pools
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                for fut in as_completed([pool.submit(_run_job, j) for j in jobs]):
                    done = fut.result()
                    print(f"[compare] finished {done} "
                          f"({(time.perf_counter() - t0) / 60:.1f} min)", flush=True)  # fmt: skip
                    plot_compare(root)
                    compare_table(root)
        print(f"[compare] all runs done in {(time.perf_counter() - t0) / 60:.1f} min")
    fig = plot_compare(root)
    table = compare_table(root)
    print(table + f"[compare] wrote {fig} and {root / 'compare.md'}")
    return load_runs(root)
