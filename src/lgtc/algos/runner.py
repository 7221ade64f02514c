"""A training run on disk: config, CSV and TensorBoard logs, atomic checkpoints, exact resume.

Layout of ``run_dir``: ``config.json``, ``progress.csv`` (one row per update), ``tb/``
(TensorBoard), ``checkpoints/step_<k>/`` and ``checkpoints/latest``. A checkpoint holds every
state the run depends on (weights, Adam moments, the trainer's and the environments' RNG
states, the environments' state and the recurrent team states), so resuming after a kill
continues bit-for-bit as if the run had never stopped (same thread count, same machine).
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path

import torch

from lgtc.algos.config import SAC_ALGOS, TrainConfig
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.sac import SACTrainer
from lgtc.checkpoint import atomic_write_text, load_checkpoint, save_checkpoint
from lgtc.configio import from_dict, to_dict
from lgtc.env import TERMS

CSV_FIELDS = (
    "update", "env_steps", "episode_return", "demand_satisfied", "collisions", "episodes",
    "mean_reward", "policy_loss", "value_loss", "regularizer", "entropy", "approx_kl",
    "clip_frac", "explained_variance", "action_std", "grad_norm_policy", "grad_norm_value",
    "steps_per_s", "rollout_s", "update_s", "wall_s", *(f"ep_{k}" for k in TERMS),
)  # fmt: skip


def make_trainer(cfg: TrainConfig) -> PPOTrainer | SACTrainer:
    """The trainer of ``cfg.algo``. A trainer exposes ``cfg``, ``update_idx``, ``env_steps``,
    ``iterate() -> logs``, ``state_tensors() -> (tensors, meta)`` and
    ``load_state_tensors(tensors, meta)``; the runner does the rest."""
    if cfg.algo in SAC_ALGOS:
        return SACTrainer(cfg)
    return PPOTrainer(cfg)


def save_trainer(tr: PPOTrainer, run_dir: str | Path, wall_s: float) -> Path:
    tensors, extra = tr.state_tensors()
    meta = {
        "config": to_dict(tr.cfg),
        "update": tr.update_idx,
        "env_steps": tr.env_steps,
        "wall_s": wall_s,
        "torch_version": torch.__version__,
        **extra,
    }
    return save_checkpoint(run_dir, tr.update_idx, tensors, meta)


def load_trainer(path: str | Path, cfg: TrainConfig | None = None) -> tuple[PPOTrainer, dict]:
    """Rebuild a trainer from a checkpoint (its own config unless ``cfg`` is given)."""
    tensors, meta = load_checkpoint(path)
    cfg = cfg or from_dict(TrainConfig, meta["config"])
    tr = make_trainer(cfg)
    tr.load_state_tensors(tensors, meta)
    tr.update_idx, tr.env_steps = int(meta["update"]), int(meta["env_steps"])
    return tr, meta


def _truncate_csv(path: Path, last_update: int) -> None:
    """Drop rows logged after the checkpoint being resumed (they will be redone)."""
    if not path.exists():
        return
    rows = list(csv.DictReader(path.open()))
    keep = [r for r in rows if float(r["update"]) <= last_update]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS)
    w.writeheader()
    w.writerows(keep)
    atomic_write_text(path, buf.getvalue())


def train(cfg: TrainConfig | None = None, resume: str | Path | None = None) -> PPOTrainer:
    """Train (or resume) a run; returns the trainer at the end."""
    if cfg is None and resume is None:
        raise ValueError("train() needs a TrainConfig or a run directory to resume")
    if cfg is not None and cfg.threads:
        torch.set_num_threads(cfg.threads)
    if resume is not None:
        tr, meta = load_trainer(resume)
        cfg, wall0 = tr.cfg, float(meta["wall_s"])
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        run = Path(resume)
        _truncate_csv(run / "progress.csv", tr.update_idx)
    else:
        assert cfg is not None
        tr, wall0, run = make_trainer(cfg), 0.0, Path(cfg.run_dir)
        run.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run / "config.json", json.dumps(to_dict(cfg), indent=1))
        atomic_write_text(run / "progress.csv", ",".join(CSV_FIELDS) + "\n")
    writer = None
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"), purge_step=tr.update_idx + 1)
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(
            total=cfg.ppo.n_updates * cfg.ppo.rollout,
            initial=tr.env_steps,
            unit="step",
            dynamic_ncols=True,
        )
    t_start = time.perf_counter()
    last: dict[str, float] = {}
    while tr.update_idx < cfg.ppo.n_updates:
        logs = tr.iterate()
        logs["wall_s"] = wall0 + time.perf_counter() - t_start
        for k in ("episode_return", "demand_satisfied", "collisions"):
            if k in logs:
                last[k] = logs[k]
        with (run / "progress.csv").open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore").writerow(logs)
        if writer is not None:
            for k, v in logs.items():
                writer.add_scalar(f"train/{k}", v, tr.env_steps)
        if bar is not None:
            bar.update(cfg.ppo.rollout)
            bar.set_postfix(
                ret=f"{last.get('episode_return', float('nan')):.3f}",
                sat=f"{last.get('demand_satisfied', float('nan')):.3f}",
                sps=f"{logs['steps_per_s']:.0f}",
            )
        out_of_time = (
            cfg.max_minutes is not None and time.perf_counter() - t_start > 60 * cfg.max_minutes
        )
        if (
            tr.update_idx % cfg.checkpoint_every == 0
            or tr.update_idx == cfg.ppo.n_updates
            or out_of_time
        ):
            save_trainer(tr, run, logs["wall_s"])
        if out_of_time:
            break
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    return tr
