"""A training run on disk: config, logs, atomic checkpoints, exact resume.

Layout of ``run_dir``: ``config.json``, ``progress.csv`` (one row per iteration: the
``COMMON_FIELDS`` then the trainer's ``log_fields``) and ``eval.csv`` (the 'csv' logger),
``tb/`` (TensorBoard), ``checkpoints/step_<k>/``, ``checkpoints/latest`` and
``checkpoints/best`` (``lgtc.algos.loggers`` for the other loggers). A checkpoint holds every
state the run depends on (weights, Adam moments, the trainer's and the environments' RNG
states, the environments' state and the recurrent team states), so resuming after a kill
continues bit-for-bit as if the run had never stopped (same thread count, same machine).

Lifecycle: a new run refuses a directory that already holds one (``RunDirError``) unless
``overwrite``; only ``TrainConfig.keep_checkpoints`` checkpoints are kept, plus the best one
(``keep_checkpoints``).

``train(cfg, on_iteration=hook)`` calls ``hook(trainer, logs)`` after every iteration (as
Stable-Baselines3's callbacks): evaluating during training needs no change to the run.
``train(resume=run_dir, extend_to=steps)`` continues a finished (or killed) run to a larger
budget; the new budget is recorded in ``config.json`` and in the checkpoints written from
then on.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import torch

from lgtc.algos.config import TrainConfig, load_train_config
from lgtc.algos.loggers import open_loggers
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.sac import SACTrainer
from lgtc.algos.trainer import COMMON_FIELDS, Trainer
from lgtc.checkpoint import atomic_write_text, load_checkpoint, save_checkpoint
from lgtc.configio import to_dict
from lgtc.threads import set_threads
from lgtc.validation import require_extra

#: The trainer class of each ``AlgoSpec.trainer``.
TRAINERS: dict[str, Callable[[TrainConfig], Trainer]] = {"ppo": PPOTrainer, "sac": SACTrainer}

OnIteration = Callable[[Trainer, dict[str, float]], None]


def make_trainer(cfg: TrainConfig) -> Trainer:
    """The trainer of ``cfg.algo`` (its ``AlgoSpec.trainer``)."""
    return TRAINERS[cfg.spec.trainer](cfg)


def csv_fields(tr: Trainer) -> tuple[str, ...]:
    """Columns of a run's ``progress.csv``."""
    return (*COMMON_FIELDS, *tr.log_fields)


def save_trainer(
    tr: Trainer, run_dir: str | Path, wall_s: float, score: float | None = None, cpu_s: float = 0.0
) -> Path:
    """Checkpoint ``tr`` under ``run_dir`` (``score``: what ranks ``checkpoints/best``;
    ``wall_s`` / ``cpu_s``: the run's wall and CPU time so far)."""
    tensors, extra = tr.state_dict()
    meta = {
        "config": to_dict(tr.cfg),
        "update": tr.iteration,
        "env_steps": tr.env_steps,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "score": score if score is not None and math.isfinite(score) else None,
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


#: What a run directory holds (``--overwrite`` removes these and nothing else).
RUN_FILES = (
    "config.json", "progress.csv", "eval.csv", "tb", "checkpoints", "wandb", "wandb_id",
    "mlruns", "mlflow_run_id",
)  # fmt: skip

Evaluate = Callable[[Trainer], dict[str, float]]


class RunDirError(ValueError):
    """A run directory that cannot be used as asked (it holds a run, or none)."""


def prepare_run_dir(run: Path, overwrite: bool) -> None:
    """Refuse a directory that already holds a run (unless ``overwrite``: then remove the
    run's files, listed in ``RUN_FILES``, and nothing else)."""
    held = [n for n in RUN_FILES if (run / n).exists()]
    if held and not overwrite:
        raise RunDirError(
            f"{run} already holds a run ({', '.join(held)}): continue it with --resume {run}, "
            "or replace it with --overwrite"
        )
    for n in held:
        p = run / n
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    run.mkdir(parents=True, exist_ok=True)


def _score_of(ck: Path | None) -> float | None:
    try:
        score = json.loads((ck / "meta.json").read_text()).get("score")  # type: ignore[operator]
    except (OSError, ValueError, TypeError):
        return None
    return score if isinstance(score, (int, float)) and math.isfinite(score) else None


def keep_checkpoints(run: Path, keep: int, latest: Path, score: float | None) -> None:
    """After ``latest`` was written with ``score``: point ``checkpoints/best`` at it when its
    score is the highest so far, then delete all but the ``keep`` newest checkpoints and the
    best one (``keep == 0``: delete none)."""
    root = run / "checkpoints"
    best_file = root / "best"
    best = root / best_file.read_text().strip() if best_file.is_file() else None
    best_score = _score_of(best) if best is not None and best.is_dir() else None
    if score is not None and math.isfinite(score) and (best_score is None or score > best_score):
        atomic_write_text(best_file, latest.name + "\n")
        best = latest
    if keep > 0:
        for d in sorted(root.glob("step_*"))[:-keep]:
            if d != best and d != latest:
                shutil.rmtree(d, ignore_errors=True)


def _say(msg: str) -> None:
    print(f"lgtc: {msg}", file=sys.stderr, flush=True)


def _budget_note(cfg: TrainConfig) -> None:
    r = cfg.run
    done = r.n_iterations * r.iteration_steps
    if r.total_steps < r.iteration_steps:
        _say(
            f"note: run.total_steps={r.total_steps} is less than one iteration "
            f"(run.iteration_steps={r.iteration_steps}): the run trains one whole iteration, "
            f"{done} env steps"
        )
    elif done != r.total_steps:
        _say(
            f"note: run.total_steps={r.total_steps} is not a multiple of run.iteration_steps="
            f"{r.iteration_steps}: the run trains {r.n_iterations} iterations, {done} env steps"
        )


def _postfix(last: dict[str, float], logs: dict[str, float], ep_steps: int) -> dict[str, str]:
    sps = f"{logs['steps_per_s']:.0f}"
    if "episode_return" not in last:
        return {"ret": f"none yet (no episode ended; one lasts {ep_steps} steps)", "sps": sps}
    return {
        "ret": f"{last['episode_return']:.3f}",
        "sat": f"{last['demand_satisfied']:.3f}",
        "sps": sps,
    }


def train(
    cfg: TrainConfig | None = None,
    resume: str | Path | None = None,
    on_iteration: OnIteration | None = None,
    extend_to: int | None = None,
    overwrite: bool = False,
    evaluate: Evaluate | None = None,
) -> Trainer:
    """Train a new run (``cfg``) or resume one (``resume``: its run directory, continued with
    its own config; ``extend_to``: first raise its ``total_steps`` to this many). A new run
    refuses a directory that already holds one unless ``overwrite``. After every iteration
    (logged, checkpointed on schedule) ``on_iteration(trainer, logs)`` is called.

    ``evaluate(trainer) -> metrics`` (optional) runs before each checkpoint: its metrics go to
    every logger as ``eval/*`` and its ``demand_satisfied`` is the checkpoint's score (without
    it, the iteration's training demand satisfied is), which ranks ``checkpoints/best``.
    Returns the trainer at the end."""
    if (cfg is None) == (resume is None):
        raise ValueError("train() needs either a TrainConfig or a run directory to resume")
    if extend_to is not None and resume is None:
        raise ValueError("extend_to extends a run being resumed: pass resume=RUN_DIR")
    if cfg is not None and cfg.threads:
        set_threads(cfg.threads)
    if resume is not None:
        run = Path(resume)
        if not run.is_dir():
            raise RunDirError(f"--resume {run}: no such run directory")
        tr, wall0, cpu0 = _resume(run, extend_to)
        cfg = tr.cfg
        if cfg.threads:
            set_threads(cfg.threads)
        at: tuple[int, int] | None = (tr.iteration, tr.env_steps)
    else:
        assert cfg is not None
        if cfg.env.assign_solver == "scip":  # before the run directory is made
            require_extra("pyscipopt", "scip", "EnvConfig.assign_solver='scip'")
        cfg.run.torch_device()  # CUDA asked and not there: refused before the run dir
        run = Path(cfg.run_dir)
        prepare_run_dir(run, overwrite)
        tr, wall0, cpu0, at = make_trainer(cfg), 0.0, 0.0, None
        atomic_write_text(run / "config.json", json.dumps(to_dict(cfg), indent=1))
    _budget_note(cfg)
    fields, n_iter, it_steps = csv_fields(tr), cfg.run.n_iterations, cfg.run.iteration_steps
    loggers = open_loggers(cfg.loggers, run, to_dict(cfg), fields, at)
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=n_iter * it_steps, initial=tr.env_steps, unit="step", dynamic_ncols=True)
    t_start = time.perf_counter()
    last: dict[str, float] = {}
    try:
        while tr.iteration < n_iter:
            # The run's time is its iterations' (collect + update): checkpoints, evaluations and
            # the hook are not training time.
            w, c = time.perf_counter(), time.process_time()
            logs = iterate(tr)
            wall0 += time.perf_counter() - w
            cpu0 += time.process_time() - c
            logs["wall_s"], logs["cpu_s"] = wall0, cpu0  # cpu_s: this process's CPU time
            if logs.get("episodes", 0) > 0:
                last.update({k: logs[k] for k in ("episode_return", "demand_satisfied")})
            for lg in loggers:
                lg.log_train(logs, tr.env_steps)
            if bar is not None:
                bar.update(it_steps)
                bar.set_postfix(_postfix(last, logs, cfg.env.max_steps))
            out_of_time = (
                cfg.max_minutes is not None and time.perf_counter() - t_start > 60 * cfg.max_minutes
            )
            if tr.iteration % cfg.checkpoint_every == 0 or tr.iteration == n_iter or out_of_time:
                score = logs.get("demand_satisfied")
                if evaluate is not None:
                    metrics = evaluate(tr)
                    score = metrics.get("demand_satisfied")
                    for lg in loggers:
                        lg.log_eval(metrics, tr.env_steps)
                path = save_trainer(tr, run, logs["wall_s"], score, logs["cpu_s"])
                keep_checkpoints(run, cfg.keep_checkpoints, path, score)
            if on_iteration is not None:
                on_iteration(tr, logs)
            if out_of_time:
                break
    finally:
        if bar is not None:
            bar.close()
        for lg in loggers:
            lg.close()
    return tr
