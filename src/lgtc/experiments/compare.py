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
import multiprocessing
import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import torch
import tyro

from lgtc.algos import ALGOS, PPOConfig, RunConfig, SACConfig, TrainConfig, Trainer
from lgtc.algos.config import load_train_config, upgrade_config_dict
from lgtc.checkpoint import CheckpointError, atomic_write_text, resolve_checkpoint
from lgtc.configio import to_dict
from lgtc.env import EnvConfig
from lgtc.eval.policy import NetPolicy
from lgtc.eval.rollout import run_episodes
from lgtc.experiments.common import mean_std
from lgtc.models import ModelConfig
from lgtc.validation import is_int, requirer

FORMAT = "lgtc-compare-run-v1"
METRICS = ("return_per_agent", "demand_satisfied", "collisions")
#: Settings that must match for a stored run to be reused (``total_steps`` may grow).
_KEY = ("algo", "seed", "eval_every", "eval_episodes", "eval_seed", "config")
_require = requirer("CompareArgs")
#: ``TrainConfig`` fields that do not change a run's results (not compared on reuse).
_LIFECYCLE = ("logger", "keep_checkpoints", "run_dir")


@dataclass(frozen=True)
class CompareArgs:
    """What ``lgtc experiment compare`` trains and how it evaluates."""

    algos: tuple[str, ...] = tuple(ALGOS)
    """Methods to compare (keys of ``lgtc.algos.ALGOS``)."""
    seeds: int = 4
    """Runs per method (seeds ``first_seed .. first_seed + seeds - 1``)."""
    first_seed: int = 0
    """Seed of the first run of each method."""
    eval_every: int = 49_152
    """Environment steps between evaluations (rounded up to whole iterations)."""
    eval_episodes: int = 50
    """Evaluation episodes (deterministic policy, the same seeded episodes for every method
    and evaluation)."""
    eval_seed: int = 100_000
    """Seed of the evaluation episodes."""
    eval_batch: int = 25
    """Environments stepped together during evaluation."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The task (default: N=10, M=4, 2 kinds per consumer)."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Network architecture (the variant is the method's)."""
    run: RunConfig = field(default_factory=RunConfig)
    """Length of each run (``total_steps``), environments and iteration size (every method)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """Hyper-parameters of the 'ppo' methods."""
    sac: SACConfig = field(default_factory=SACConfig)
    """Hyper-parameters of the 'sac' methods."""
    threads: int = 1
    """torch threads per run."""
    workers: int = 1
    """Runs trained at once, each in its own process (``threads`` threads each); with more
    than one, the costliest runs (SAC) start first. A run's result does not depend on it."""
    keep_checkpoints: bool = False
    """Keep every checkpoint of the runs (default: only the latest)."""
    ray: str | None = None
    """Run each (method, seed) as a Ray task instead of ``workers`` processes (the
    ``lgtc[ray]`` extra): 'local' (``--ray`` alone) starts a Ray on this machine with
    ``workers`` CPUs, bound to 127.0.0.1; an address (``HOST:6379``, 'auto') joins a cluster
    started with ``ray start --head`` (``out`` must then be on a file system every node
    sees). The runs and their results are the same as with ``--workers``."""

    def __post_init__(self) -> None:
        bad = [a for a in self.algos if a not in ALGOS]
        _require(not bad, "algos", f"methods of {tuple(ALGOS)}", self.algos)
        for name in ("seeds", "eval_every", "eval_episodes", "eval_batch", "threads", "workers"):
            v = getattr(self, name)
            _require(is_int(v) and v >= 1, name, "integers >= 1", v)

    @classmethod
    def from_preset(cls, base: TrainConfig) -> CompareArgs:
        """The default arguments with the task, network, run and PPO section of ``base`` (a
        preset; ``experiment compare --preset NAME``)."""
        return cls(env=base.env, model=base.model, run=base.run, ppo=base.ppo)

    def train_config(self, algo: str, seed: int, run_dir: str | Path) -> TrainConfig:
        """The ``TrainConfig`` of one run (no TensorBoard, no progress bar)."""
        return TrainConfig(
            algo=algo, env=self.env, model=self.model, run=self.run, ppo=self.ppo, sac=self.sac,
            seed=seed, run_dir=str(run_dir), threads=self.threads, tensorboard=False,
            progress=False,
        )  # fmt: skip


def _label(algo: str) -> str:
    return ALGOS[algo].label if algo in ALGOS else algo


def evaluate(tr: Trainer, episodes: int, seed: int, batch_size: int) -> dict[str, float]:
    """Mean and std over ``episodes`` fixed-seed episodes of the trainer's deterministic
    policy on its task."""
    r = run_episodes(tr.cfg.env, NetPolicy.of(tr.policy, tr.cfg), episodes, seed, batch_size)
    out = {k: r[k] for m in METRICS for k in (m, f"{m}_std")}
    out["eval_s"] = r["wall_s"]
    return out


def eval_points(total: int, every: int, iteration: int) -> list[int]:
    """Environment steps after which a run of budget ``total`` is evaluated: the end of the
    iteration that reaches each multiple of ``every`` (and ``total``)."""
    pts = {
        -(-min(k * every, total) // iteration) * iteration for k in range(1, -(-total // every) + 1)
    }
    return sorted(pts)


def _latest_meta(run_dir: Path) -> dict | None:
    try:
        return json.loads((resolve_checkpoint(run_dir) / "meta.json").read_text())
    except (CheckpointError, OSError, ValueError):
        return None


def _prune_checkpoints(run_dir: Path) -> None:
    """Keep only the latest checkpoint (a SAC checkpoint holds the whole replay buffer)."""
    try:
        latest = resolve_checkpoint(run_dir)
    except CheckpointError:
        return
    for d in (run_dir / "checkpoints").glob("step_*"):
        if d != latest:
            shutil.rmtree(d, ignore_errors=True)


def _settings(record: dict) -> dict:
    """The settings of a run record that must match for it to be reused."""
    out = {k: record.get(k) for k in _KEY}
    if isinstance(out["config"], dict):
        try:  # every field, with the defaults of fields added since the record was written
            out["config"] = json.loads(json.dumps(to_dict(load_train_config(out["config"]))))
        except (ValueError, TypeError):
            out["config"] = upgrade_config_dict(out["config"])
        out["config"].get("run", {}).pop("total_steps", None)  # the budget may grow
        for k in _LIFECYCLE:
            out["config"].pop(k, None)
    return out


def record_header(cfg: TrainConfig, args: CompareArgs) -> dict:
    """The settings a run record starts with (as read back from its JSON file)."""
    full = {
        "format": FORMAT, "algo": cfg.algo, "seed": cfg.seed, "total_steps": cfg.run.total_steps,
        "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
        "eval_seed": args.eval_seed, "config": to_dict(cfg),
    }  # fmt: skip
    return json.loads(json.dumps(full))  # tuples -> lists


def same_settings(a: dict, b: dict) -> list[str]:
    """The settings (``_KEY``) in which two run records differ."""
    sa, sb = _settings(a), _settings(b)
    return [k for k in _KEY if sa[k] != sb[k]]


def train_with_evals(cfg: TrainConfig, args: CompareArgs, json_path: str | Path) -> dict:
    """Train ``cfg`` (its ``run.total_steps``) with an evaluation before training and at every
    ``eval_points``; write the record to ``json_path`` after each evaluation. A complete
    record with the same settings is returned without training."""
    from lgtc.algos.runner import make_trainer, train

    json_path, run_dir = Path(json_path), Path(cfg.run_dir)
    total = cfg.run.total_steps
    full = record_header(cfg, args)
    evals: list[dict] = []
    if json_path.exists():
        old = json.loads(json_path.read_text())
        diff = same_settings(full, old)
        if diff:
            raise ValueError(
                f"{json_path} was made with other settings ({', '.join(diff)}): "
                "use another --out or delete it"
            )
        evals = old["evals"]
    meta = _latest_meta(run_dir)
    done = int(meta["env_steps"]) if meta else 0
    evals = [e for e in evals if e["env_steps"] <= done]  # redo what the run lost
    record = {**full, "evals": evals, "complete": False}
    points = eval_points(total, args.eval_every, cfg.run.iteration_steps)
    if evals and evals[-1]["env_steps"] >= points[-1]:
        record["complete"] = True
        atomic_write_text(json_path, json.dumps(record, indent=1))
        return record

    def log(tr: Trainer, wall: float, cpu: float) -> None:
        evals.append({"env_steps": tr.env_steps, "wall_s": wall, "cpu_s": cpu,
                      **evaluate(tr, args.eval_episodes, args.eval_seed, args.eval_batch)})  # fmt: skip
        record["complete"] = tr.env_steps >= points[-1]
        atomic_write_text(json_path, json.dumps(record, indent=1))
        e = evals[-1]
        print(
            f"[compare] {cfg.algo} seed {cfg.seed}: {tr.env_steps} steps, return/agent "
            f"{e['return_per_agent']:.3f}, demand satisfied {e['demand_satisfied']:.3f}, "
            f"train {wall:.0f} s",
            flush=True,
        )

    def on_iteration(tr: Trainer, logs: dict[str, float]) -> None:
        if tr.env_steps in points and (not evals or evals[-1]["env_steps"] < tr.env_steps):
            log(tr, logs["wall_s"], logs["cpu_s"])
            if not args.keep_checkpoints:
                _prune_checkpoints(run_dir)

    if not evals:  # the initial policy (the same whether or not the run has started)
        log(make_trainer(cfg), 0.0, 0.0)
    if meta is None:  # nothing to resume (a run killed before its first checkpoint restarts)
        train(cfg, on_iteration=on_iteration, overwrite=True)
    else:
        stored = upgrade_config_dict(meta["config"])["run"]["total_steps"]
        if stored > total:
            raise ValueError(
                f"{run_dir} was trained for total_steps={stored} > {total}: use another --out"
            )
        extend = total if total > stored else None
        train(resume=run_dir, on_iteration=on_iteration, extend_to=extend)
    if not args.keep_checkpoints:
        _prune_checkpoints(run_dir)
    return record


def _run_job(job: tuple[TrainConfig, CompareArgs, Path]) -> dict:
    """One comparison run in a worker process or a Ray task (``job`` = ``train_with_evals``'
    arguments); its record."""
    cfg = job[0]
    torch.set_num_threads(max(cfg.threads, 1))
    return train_with_evals(*job)


def _run_ray_job(task: tuple[tuple[TrainConfig, CompareArgs, Path], str]) -> dict:
    """``_run_job`` as a Ray task, in the driver's working directory (the paths of a job are
    relative to it)."""
    job, cwd = task
    if os.path.isdir(cwd):
        os.chdir(cwd)
    return _run_job(job)


REFERENCE = "reference.json"
REFERENCE_FORMAT = "lgtc-compare-reference-v1"


def write_reference(args: CompareArgs, out: str | Path) -> dict:
    """The centralized expert and the scripted heuristic on the comparison's evaluation
    episodes (its task, ``eval_episodes``, ``eval_seed``): the reference lines of Fig. 4,
    written to ``out/reference.json`` (kept while these settings are the same)."""
    from lgtc.control.expert import Expert
    from lgtc.control.heuristic import NearestDemandHeuristic

    path = Path(out) / REFERENCE
    key = json.loads(json.dumps({"env": to_dict(args.env), "eval_episodes": args.eval_episodes,
                                 "eval_seed": args.eval_seed}))  # fmt: skip
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("format") == REFERENCE_FORMAT and all(old.get(k) == v for k, v in key.items()):
            return old
    rec: dict = {"format": REFERENCE_FORMAT, **key}
    for name, pol in (
        ("expert", Expert(args.env)),
        ("heuristic", NearestDemandHeuristic(args.env)),
    ):
        r = run_episodes(args.env, pol, args.eval_episodes, args.eval_seed, args.eval_batch)
        rec[name] = {k: r[k] for m in METRICS for k in (m, f"{m}_std")}
    atomic_write_text(path, json.dumps(rec, indent=1))
    return rec


# ---------------------------------------------------------------------- figures from JSON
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


# ---------------------------------------------------------------------- command
def run_compare(args: CompareArgs, out: str | Path) -> dict[str, list[dict]]:
    """Train every method for every seed (resuming what ``out`` holds), evaluating as they
    train; redraw the figure and the table after each run. Returns ``load_runs(out)``."""
    root = Path(out)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    write_reference(args, root)
    jobs = []
    for algo in args.algos:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            name = f"{algo}_s{seed}"
            cfg = args.train_config(algo, seed, root / "train" / name)
            jobs.append((cfg, args, root / "runs" / f"{name}.json"))
    if args.ray is not None:
        from lgtc.eval.distributed import run_tasks, start_ray, stop_ray

        started = start_ray(args.ray, num_cpus=args.workers)
        try:
            jobs.sort(key=lambda j: -j[0].spec.cost)
            tasks = [(j, os.getcwd()) for j in jobs]
            for ((cfg, _, path), _), record in run_tasks(_run_ray_job, tasks, args.threads):
                atomic_write_text(path, json.dumps(record, indent=1))  # a node's record, here
                print(f"[compare] finished {cfg.algo} seed {cfg.seed} on Ray "
                      f"({(time.perf_counter() - t0) / 60:.1f} min)", flush=True)  # fmt: skip
                plot_compare(root)
                compare_table(root)
        finally:
            stop_ray(started)
    elif args.workers == 1:
        for job in jobs:
            train_with_evals(*job)
            plot_compare(root)
            compare_table(root)
    else:
        jobs.sort(key=lambda j: -j[0].spec.cost)  # longest first (stable)
        ctx = multiprocessing.get_context("spawn")  # no forked torch thread pools
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx) as pool:
            futures = {pool.submit(_run_job, j): j[0] for j in jobs}
            for fut in as_completed(futures):
                fut.result()
                done = f"{futures[fut].algo} seed {futures[fut].seed}"
                print(f"[compare] finished {done} "
                      f"({(time.perf_counter() - t0) / 60:.1f} min)", flush=True)  # fmt: skip
                plot_compare(root)
                compare_table(root)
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
        ``--run.total-steps``, ``--ppo.lr``...; ``--preset NAME``, first, starts the env,
        model, run and ppo sections from a named recipe). Rerunning resumes. ``--ray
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


make_compare_command = compare_command_for
compare_command = compare_command_for(CompareArgs())
