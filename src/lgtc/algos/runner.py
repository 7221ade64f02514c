"""A training run on disk: config, CSV and TensorBoard logs, atomic checkpoints, exact resume.

Layout of ``run_dir``: ``config.json``, ``progress.csv`` (one row per iteration: the
``COMMON_FIELDS`` then the trainer's ``log_fields``), ``tb/`` (TensorBoard),
``checkpoints/step_<k>/`` and ``checkpoints/latest``. A checkpoint holds every state the run
depends on (weights, Adam moments, the trainer's and the environments' RNG states, the
environments' state and the recurrent team states), so resuming after a kill continues
bit-for-bit as if the run had never stopped (same thread count, same machine).

``train(cfg, on_iteration=hook)`` calls ``hook(trainer, logs)`` after every iteration (as
Stable-Baselines3's callbacks): evaluating during training needs no change to the run.
``train(resume=run_dir, extend_to=steps)`` continues a finished (or killed) run to a larger
budget; the new budget is recorded in ``config.json`` and in the checkpoints written from
then on.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import torch

from lgtc.algos.config import TrainConfig, load_train_config
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.sac import SACTrainer
from lgtc.algos.trainer import COMMON_FIELDS, Trainer
from lgtc.checkpoint import atomic_write_text, load_checkpoint, save_checkpoint
from lgtc.configio import to_dict

#: The trainer class of each ``AlgoSpec.trainer``.
TRAINERS: dict[str, Callable[[TrainConfig], Trainer]] = {"ppo": PPOTrainer, "sac": SACTrainer}

OnIteration = Callable[[Trainer, dict[str, float]], None]


def make_trainer(cfg: TrainConfig) -> Trainer:
    """The trainer of ``cfg.algo`` (its ``AlgoSpec.trainer``)."""
    return TRAINERS[cfg.spec.trainer](cfg)


def csv_fields(tr: Trainer) -> tuple[str, ...]:
    """Columns of a run's ``progress.csv``."""
    return (*COMMON_FIELDS, *tr.log_fields)


def save_trainer(tr: Trainer, run_dir: str | Path, wall_s: float, cpu_s: float = 0.0) -> Path:
    tensors, extra = tr.state_dict()
    meta = {
        "config": to_dict(tr.cfg),
        "update": tr.iteration,
        "env_steps": tr.env_steps,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "torch_version": torch.__version__,
        **extra,
    }
    return save_checkpoint(run_dir, tr.iteration, tensors, meta)


def load_trainer(path: str | Path, cfg: TrainConfig | None = None) -> tuple[Trainer, dict]:
    """Rebuild a trainer from a checkpoint (its own config unless ``cfg`` is given)."""
    tensors, meta = load_checkpoint(path)
    cfg = cfg or load_train_config(meta["config"])
    tr = make_trainer(cfg)
    tr.load_state_dict(tensors, meta)
    tr.iteration, tr.env_steps = int(meta["update"]), int(meta["env_steps"])
    return tr, meta


def iterate(tr: Trainer) -> dict[str, float]:
    """One iteration: ``collect`` / ``update`` pairs until ``run.iteration_steps`` transitions
    are in; the logged row (update figures averaged over the iteration)."""
    t0 = time.perf_counter()
    t_collect = t_update = 0.0
    start, acc = tr.env_steps, {}
    while tr.env_steps - start < tr.cfg.run.iteration_steps:
        ta = time.perf_counter()
        data = tr.collect()
        tb = time.perf_counter()
        for k, v in tr.update(data).items():
            acc.setdefault(k, []).append(v)
        t_collect, t_update = t_collect + tb - ta, t_update + time.perf_counter() - tb
    tr.iteration += 1
    logs = {k: sum(v) / len(v) for k, v in acc.items()}
    logs.update(tr.stats.pop())
    logs.update(tr.status())
    logs.update(
        iteration=float(tr.iteration), env_steps=float(tr.env_steps),
        collect_s=t_collect, update_s=t_update,
        steps_per_s=(tr.env_steps - start) / max(time.perf_counter() - t0, 1e-9),
    )  # fmt: skip
    return logs


def _truncate_csv(path: Path, last_iteration: int, fieldnames: tuple[str, ...]) -> None:
    """Drop rows logged after the checkpoint being resumed (they will be redone); the file is
    rewritten with ``fieldnames`` (a log written before issue 11 numbers rows by ``update``)."""
    if not path.exists():
        return
    rows = list(csv.DictReader(path.open()))
    keep = []
    for r in rows:
        if "iteration" not in r:
            r["iteration"] = r.pop("update", "0")
        if float(r["iteration"]) <= last_iteration:
            keep.append(r)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fieldnames, extrasaction="ignore")
    w.writeheader()
    w.writerows(keep)
    atomic_write_text(path, buf.getvalue())


def _resume(run: Path, extend_to: int | None) -> tuple[Trainer, float, float]:
    tr, meta = load_trainer(run)
    if extend_to is not None:
        old = tr.cfg.run.total_steps
        if not isinstance(extend_to, int) or extend_to < old:
            raise ValueError(
                f"extend_to={extend_to!r} is invalid: accepted values are integers >= the run's "
                f"total_steps={old}"
            )
        tr.cfg = replace(tr.cfg, run=replace(tr.cfg.run, total_steps=extend_to))
        atomic_write_text(run / "config.json", json.dumps(to_dict(tr.cfg), indent=1))
    return tr, float(meta["wall_s"]), float(meta.get("cpu_s", 0.0))


def train(
    cfg: TrainConfig | None = None,
    resume: str | Path | None = None,
    on_iteration: OnIteration | None = None,
    extend_to: int | None = None,
) -> Trainer:
    """Train a new run (``cfg``) or resume one (``resume``: its run directory, continued with
    its own config; ``extend_to``: first raise its ``total_steps`` to this many). After every
    iteration (logged, checkpointed on schedule) ``on_iteration(trainer, logs)`` is called.
    Returns the trainer at the end."""
    if (cfg is None) == (resume is None):
        raise ValueError("train() needs either a TrainConfig or a run directory to resume")
    if extend_to is not None and resume is None:
        raise ValueError("extend_to extends a run being resumed: pass resume=RUN_DIR")
    if cfg is not None and cfg.threads:
        torch.set_num_threads(cfg.threads)
    if resume is not None:
        run = Path(resume)
        tr, wall0, cpu0 = _resume(run, extend_to)
        cfg = tr.cfg
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        _truncate_csv(run / "progress.csv", tr.iteration, csv_fields(tr))
    else:
        assert cfg is not None
        tr, wall0, cpu0, run = make_trainer(cfg), 0.0, 0.0, Path(cfg.run_dir)
        run.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run / "config.json", json.dumps(to_dict(cfg), indent=1))
        atomic_write_text(run / "progress.csv", ",".join(csv_fields(tr)) + "\n")
    fields, n_iter, it_steps = csv_fields(tr), cfg.run.n_iterations, cfg.run.iteration_steps
    writer = None
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"), purge_step=tr.iteration + 1)
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=n_iter * it_steps, initial=tr.env_steps, unit="step", dynamic_ncols=True)
    t_start, c_start = time.perf_counter(), time.process_time()
    last: dict[str, float] = {}
    while tr.iteration < n_iter:
        logs = iterate(tr)
        logs["wall_s"] = wall0 + time.perf_counter() - t_start
        logs["cpu_s"] = cpu0 + time.process_time() - c_start  # this process's CPU time
        for k in ("episode_return", "demand_satisfied", "collisions"):
            if k in logs:
                last[k] = logs[k]
        with (run / "progress.csv").open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=fields, extrasaction="ignore").writerow(logs)
        if writer is not None:
            for k, v in logs.items():
                writer.add_scalar(f"train/{k}", v, tr.env_steps)
        if bar is not None:
            bar.update(it_steps)
            bar.set_postfix(
                ret=f"{last.get('episode_return', float('nan')):.3f}",
                sat=f"{last.get('demand_satisfied', float('nan')):.3f}",
                sps=f"{logs['steps_per_s']:.0f}",
            )
        out_of_time = (
            cfg.max_minutes is not None and time.perf_counter() - t_start > 60 * cfg.max_minutes
        )
        if tr.iteration % cfg.checkpoint_every == 0 or tr.iteration == n_iter or out_of_time:
            save_trainer(tr, run, logs["wall_s"], logs["cpu_s"])
        if on_iteration is not None:
            on_iteration(tr, logs)
        if out_of_time:
            break
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    return tr
