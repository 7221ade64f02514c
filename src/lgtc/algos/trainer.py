"""What the runner needs of a training method (``Trainer``), and the episode figures every
method logs (``EpisodeStats``).

The runner (``lgtc.algos.runner``) drives any ``Trainer`` the same way: one *iteration* is
``RunConfig.iteration_steps`` transitions, made of ``collect`` / ``update`` pairs (PPO: one
rollout and one update; SAC: one batched environment step and its gradient steps); then a
row of ``COMMON_FIELDS + trainer.log_fields`` is logged, a checkpoint is written on schedule
and the ``on_iteration`` hook is called.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

from lgtc.algos.config import TrainConfig
from lgtc.env import TERMS, ResourceEnv
from lgtc.models import LGTCNet

#: Columns every method logs, one row per iteration (``ep_*``: mean over the episodes that
#: ended in the iteration of each reward term's episode sum, mean over agents).
COMMON_FIELDS = (
    "iteration", "env_steps", "episode_return", "demand_satisfied", "collisions", "episodes",
    "mean_reward", "steps_per_s", "collect_s", "update_s", "wall_s", "cpu_s",
    *(f"ep_{k}" for k in TERMS),
)  # fmt: skip


@runtime_checkable
class Trainer(Protocol):
    """A training method as the runner drives it. It owns its environments, networks,
    optimizers and every RNG, so that ``state_dict`` is everything an exact resume needs."""

    log_fields: tuple[str, ...]
    """Method-specific columns of the logged rows (after ``COMMON_FIELDS``; a PPO run with
    ``mixed_update = 'joint'`` adds each extra size's episode figures, ``team{k}_*``)."""
    cfg: TrainConfig
    device: torch.device
    """Where its tensors live (``RunConfig.device``, resolved)."""
    policy: LGTCNet
    """The acting network (``lgtc.eval.policy.NetPolicy`` runs it)."""
    env: ResourceEnv
    stats: EpisodeStats
    """Figures of the finished episodes, popped by the runner once per iteration."""
    iteration: int
    """Iterations done."""
    env_steps: int
    """Transitions collected so far (``collect`` advances it)."""

    def collect(self) -> Any:
        """Step the environments (``stats`` sees every step); what ``update`` learns from."""
        ...

    def update(self, data: Any) -> dict[str, float]:
        """Learn from ``collect``'s output; the figures of ``log_fields`` it measured (the
        runner averages them over the iteration)."""
        ...

    def status(self) -> dict[str, float]:
        """Counters of the trainer's state at the end of an iteration (logged as they are)."""
        ...

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        """``(tensors, meta)``: tensors for safetensors, a JSON-able rest."""
        ...

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        """Restore ``state_dict``'s output (a trainer built from the same config)."""
        ...


class EpisodeStats:
    """Running per-env episode sums (return and each reward term, mean over agents), the mean
    step reward, and the figures of the episodes finished since the last ``pop``."""

    def __init__(self, B: int, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)  # the environments' (``RunConfig.device``)
        self.ret = torch.zeros(B, device=self.device)  # [B] running return, mean over agents
        # [terms, B] running sums per reward term
        self.terms = torch.zeros(len(TERMS), B, device=self.device)
        self.finished: list[dict[str, float]] = []
        self._reward_sum, self._reward_n = 0.0, 0

    def add(self, reward: torch.Tensor, info: dict) -> None:
        """One batched step: ``reward [B, N]`` and the env's ``info``."""
        self.ret += reward.mean(-1)
        self.terms += torch.stack([info["terms"][k].mean(-1) for k in TERMS])
        self._reward_sum += float(reward.double().sum())
        self._reward_n += reward.numel()

    def finish(self, done: torch.Tensor, info: dict, env: ResourceEnv) -> None:
        """Close the episodes of the environments ``done [B]`` (before they are reset)."""
        for b in done.nonzero().squeeze(-1).tolist():
            row = {"episode_return": self.ret[b].item(), "demand_satisfied": info["demand_satisfied"][b].item(),
                   "collisions": float(env.collisions[b].item())}  # fmt: skip
            row.update({f"ep_{k}": self.terms[t, b].item() for t, k in enumerate(TERMS)})
            self.finished.append(row)
        self.ret[done] = 0.0
        self.terms[:, done] = 0.0

    def pop(self) -> dict[str, float]:
        """Means over the finished episodes (and ``episodes``, their number; nothing when none
        finished) and ``mean_reward`` over the steps since the last ``pop``."""
        out: dict[str, float] = {}
        if self.finished:
            n = len(self.finished)
            out = {k: sum(r[k] for r in self.finished) / n for k in self.finished[0]}
            out["episodes"] = float(n)
        if self._reward_n:
            out["mean_reward"] = self._reward_sum / self._reward_n
        self.finished, self._reward_sum, self._reward_n = [], 0.0, 0
        return out

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The running sums (episodes in progress) for a checkpoint."""
        return {"ep_ret": self.ret, "ep_terms": self.terms}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        self.ret = tensors["ep_ret"].to(self.device, copy=True)
        self.terms = tensors["ep_terms"].to(self.device, copy=True)
