"""Uniform replay of team transitions for the off-policy SAC baselines (paper §IV, Table I).

One *transition* is one environment step of one environment with all its agents: the team
observation (every ``Obs`` field of that environment, ``S`` and ``active`` included), the
actions ``[N, n]`` sent to the environment, the team reward, the next observation (before any
reset), ``terminated`` and ``truncated`` (kept apart) and the valid mask (``obs.active``).

[choice] Team reward ``r = (1/N) sum_i rw_i`` over all ``N`` agents (disabled agents' ``rw_i``
are 0; ``lgtc.algos.registry.team_reward``): the paper's TD target regresses ``rw(s, a)``, a
team reward, and the mean keeps the scale of the per-agent return that every method reports.

A truncation (``max_steps`` reached) bootstraps from the stored next observation; only a
termination cuts the bootstrap (``lgtc.algos.sac.td_target`` uses ``terminated`` alone).

The buffer is a ring of preallocated tensors (``capacity`` rows) on one device (the trainer's
``RunConfig.device``); ``sample`` draws indices uniformly with replacement from a (CPU)
``torch.Generator``, moves them to that device and returns exactly the stored rows.
``state_tensors`` / ``load_state_tensors`` save the filled rows and the write position, so a
resumed run samples exactly what an uninterrupted one would.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from lgtc.env.obs import BATCHED_FIELDS as _OBS
from lgtc.env.obs import Obs


@dataclass(frozen=True)
class ReplayBatch:
    """A sample of ``b`` transitions; ``obs``/``next_obs`` fields are ``[b, ...]``."""

    obs: Obs
    actions: torch.Tensor
    """[b, N, n] actions sent to the environment (SAC: the squashed, clipped velocities)."""
    reward: torch.Tensor
    """[b] team reward (mean over the N agents of rw_i)."""
    next_obs: Obs
    terminated: torch.Tensor
    """[b] bool, no bootstrap."""
    truncated: torch.Tensor
    """[b] bool, episode cut by the time limit (bootstrapped from ``next_obs``)."""
    valid: torch.Tensor
    """[b, N] bool, agent active at the step (``obs.active``)."""


class ReplayBuffer:
    """Ring buffer of ``capacity`` team transitions of fixed ``N, M, K, n``.

    Args:
        capacity: number of transitions kept (Table I: 20000); the oldest are overwritten.
        example: an ``Obs`` (any batch size) giving the shapes and dtypes of the fields.
        action_dim: n.
        device: where the rows are stored (default: ``example``'s device).
    """

    def __init__(
        self,
        capacity: int,
        example: Obs,
        action_dim: int,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity={capacity!r} is invalid: accepted values are integers >= 1")
        self.capacity = capacity
        dev = self.device = example.agent_pos.device if device is None else torch.device(device)
        self.kind_mode = example.kind_mode.to(dev, copy=True)
        N = example.n_agents
        dtype = example.agent_pos.dtype
        self.store: dict[str, torch.Tensor] = {}
        for name in _OBS:
            ref = getattr(example, name)
            shape = (capacity, *ref.shape[1:])
            self.store[f"obs.{name}"] = torch.zeros(shape, dtype=ref.dtype, device=dev)
            self.store[f"next_obs.{name}"] = torch.zeros(shape, dtype=ref.dtype, device=dev)
        self.store["actions"] = torch.zeros(capacity, N, action_dim, dtype=dtype, device=dev)
        self.store["reward"] = torch.zeros(capacity, dtype=dtype, device=dev)
        self.store["terminated"] = torch.zeros(capacity, dtype=torch.bool, device=dev)
        self.store["truncated"] = torch.zeros(capacity, dtype=torch.bool, device=dev)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: Obs,
        actions: torch.Tensor,
        reward: torch.Tensor,
        next_obs: Obs,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
    ) -> None:
        """Store the ``B`` transitions of one batched step (rows in environment order).

        Args:
            obs: observation before the step, fields ``[B, ...]``.
            actions: ``[B, N, n]``.
            reward: ``[B]`` team reward (``team_reward`` of the per-agent rewards).
            next_obs: observation returned by the step, before any reset.
            terminated: ``[B]`` bool.
            truncated: ``[B]`` bool.
        """
        B = obs.batch_size
        if obs.batch_size > self.capacity:
            raise ValueError(f"cannot add {B} transitions to a buffer of capacity {self.capacity}")
        if reward.shape != (B,):
            raise ValueError(f"reward must be the [B] team reward, got {tuple(reward.shape)}")
        if not torch.equal(obs.kind_mode.to(self.device), self.kind_mode):
            raise ValueError("the kinds' depletion modes changed: one buffer holds one task")
        rows = (self.ptr + torch.arange(B, device=self.device)) % self.capacity
        vals = {f"obs.{n}": getattr(obs, n) for n in _OBS}
        vals.update({f"next_obs.{n}": getattr(next_obs, n) for n in _OBS})
        vals.update(actions=actions, reward=reward, terminated=terminated, truncated=truncated)
        for k, v in vals.items():
            dst = self.store[k]
            if tuple(v.shape[1:]) != tuple(dst.shape[1:]) or v.shape[0] != B:
                raise ValueError(f"{k} has shape {tuple(v.shape)}, expected {(B, *dst.shape[1:])}")
            dst[rows] = v.detach().to(device=dst.device, dtype=dst.dtype)
        self.ptr = (self.ptr + B) % self.capacity
        self.size = min(self.size + B, self.capacity)

    def get(self, idx: torch.Tensor) -> ReplayBatch:
        """The stored transitions at rows ``idx`` (long ``[b]``), as copies."""
        s = self.store
        obs = Obs(**{n: s[f"obs.{n}"][idx] for n in _OBS}, kind_mode=self.kind_mode)
        nxt = Obs(**{n: s[f"next_obs.{n}"][idx] for n in _OBS}, kind_mode=self.kind_mode)
        return ReplayBatch(
            obs=obs,
            actions=s["actions"][idx],
            reward=s["reward"][idx],
            next_obs=nxt,
            terminated=s["terminated"][idx],
            truncated=s["truncated"][idx],
            valid=obs.active,
        )

    def sample(self, batch_size: int, generator: torch.Generator) -> ReplayBatch:
        """``batch_size`` transitions drawn uniformly, with replacement, from the filled rows."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        idx = torch.randint(self.size, (batch_size,), generator=generator)
        return self.get(idx.to(self.device))

    # ------------------------------------------------------------------ state
    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The filled rows, the write position and the size (for an exact resume)."""
        t = {k: v[: self.size].clone() for k, v in self.store.items()}
        t["ptr_size"] = torch.tensor([self.ptr, self.size], dtype=torch.long)
        t["kind_mode"] = self.kind_mode.clone()
        return t

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        missing = [k for k in (*self.store, "ptr_size", "kind_mode") if k not in tensors]
        if missing:
            raise ValueError(f"replay state is missing {missing}")
        ptr, size = (int(x) for x in tensors["ptr_size"])
        if not 0 <= size <= self.capacity or not 0 <= ptr < self.capacity:
            raise ValueError(
                f"replay state has ptr={ptr}, size={size}: incompatible with capacity {self.capacity}"
            )
        for k, dst in self.store.items():
            src = tensors[k]
            if src.shape != (size, *dst.shape[1:]):
                raise ValueError(
                    f"replay state {k} has shape {tuple(src.shape)}, expected {(size, *dst.shape[1:])}"
                )
            dst.zero_()
            dst[:size] = src.to(device=dst.device, dtype=dst.dtype)
        self.ptr, self.size = ptr, size
        self.kind_mode = tensors["kind_mode"].to(self.device, copy=True)
