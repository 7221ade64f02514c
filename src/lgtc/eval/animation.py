"""An episode of any policy as an animation (GIF / MP4): ``record_episode``."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch

from lgtc.env import EnvConfig, Policy, ResourceEnv
from lgtc.env.render import Snapshot, check_animation_path, write_episode
from lgtc.eval.rollout import Step, run_episodes
from lgtc.validation import is_int, require


@dataclass(frozen=True)
class EpisodeRecord:
    """What :func:`record_episode` wrote and measured."""

    path: Path
    frames: int
    steps: int
    demand_satisfied: float
    mean_return: float  # per agent, summed over the episode


def record_episode(
    env_cfg: EnvConfig,
    policy: Policy,
    seed: int,
    path: str | os.PathLike,
    env_index: int = 0,
    batch_size: int = 1,
    every: int = 2,
    fps: int = 10,
    dpi: int = 80,
    progress: bool = False,
) -> EpisodeRecord:
    """Run one episode (``ResourceEnv(env_cfg, batch_size, seed=seed)``) with ``policy``
    (``run_episodes``) and write the animation of environment ``env_index`` to ``path``
    (``.gif`` / ``.mp4``): the first state, every ``every``-th step and the last step, at
    ``fps`` frames per second. ``progress``: a progress bar for the episode, then for the
    frames."""
    check_animation_path(path)
    require(is_int(every) and every >= 1, "every", "integers >= 1", every)
    require(
        is_int(env_index) and 0 <= env_index < batch_size,
        "env_index",
        f"in [0, batch_size={batch_size})",
        env_index,
    )
    snaps: list[Snapshot] = []
    ret = torch.zeros(env_cfg.n_agents, dtype=torch.float64)

    def on_reset(env: ResourceEnv) -> None:
        snaps.append(Snapshot.from_env(env, env_index))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=env_cfg.max_steps, desc="episode", unit="step", dynamic_ncols=True)

    def on_step(s: Step) -> None:
        if bar is not None:
            bar.update(1)
        ret.add_(s.reward[env_index].double())
        k = int(s.env.steps[env_index])
        if k == env_cfg.max_steps or k % every == 0:
            snaps.append(Snapshot.from_env(s.env, env_index))

    run_episodes(env_cfg, policy, batch_size, seed, batch_size, on_reset=on_reset, on_step=on_step)
    on_frame = None
    if bar is not None:
        bar.close()
        bar = tqdm(total=len(snaps), desc=f"frames -> {Path(path).name}", unit="frame",
                   dynamic_ncols=True)  # fmt: skip
        on_frame = lambda _k: bar.update(1)  # noqa: E731
    try:
        out = write_episode(snaps, path, fps=fps, dpi=dpi, on_frame=on_frame)
    finally:
        if bar is not None:
            bar.close()
    return EpisodeRecord(
        out, len(snaps), env_cfg.max_steps, snaps[-1].demand_satisfied, float(ret.mean())
    )
