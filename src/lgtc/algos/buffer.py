"""Rollout storage for recurrent IPPO, and its split into BPTT sequence chunks.

Recurrent state (documented choice): during the rollout the LGTC team states of the policy
and of the value network are stored *before* each step. The update re-runs each network over
chunks of ``chunk_len`` consecutive steps of one environment, starting from the stored state
at the chunk's first step (detached), with backpropagation through time inside the chunk and
the state reset to ``x(0)`` where an episode starts inside a chunk. This is the stored-state
scheme of recurrent PPO: the start-of-chunk states are slightly stale after the first epoch,
which PPO's clipping tolerates; longer chunks reduce the staleness at a higher cost.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from lgtc.env.obs import Obs


def stack_obs(seq: list[Obs]) -> Obs:
    """Stack a list of ``Obs`` (batch ``[B, ...]``) into ``[T, B, ...]`` fields."""
    kw = {}
    for f in fields(Obs):
        if f.name == "kind_mode":
            kw[f.name] = seq[0].kind_mode
        else:
            kw[f.name] = torch.stack([getattr(o, f.name) for o in seq])
    return Obs(**kw)


def obs_at(obs: Obs, t: int) -> Obs:
    """Time slice ``t`` of a time-stacked ``Obs``."""
    return Obs(
        **{
            f.name: (getattr(obs, f.name) if f.name == "kind_mode" else getattr(obs, f.name)[t])
            for f in fields(Obs)
        }
    )


def to_chunks(x: torch.Tensor, chunk_len: int) -> torch.Tensor:
    """``[T, B, ...] -> [L, C * B, ...]`` with ``T = C L``; sequence ``c * B + b`` is chunk ``c``
    of environment ``b``."""
    T, B = x.shape[:2]
    C = T // chunk_len
    y = x.reshape(C, chunk_len, B, *x.shape[2:])  # [C, L, B, ...]
    return y.transpose(0, 1).reshape(chunk_len, C * B, *x.shape[2:])


def select_seqs(obs: Obs, idx: torch.Tensor) -> Obs:
    """Sequences ``idx`` of a chunked ``Obs`` (fields ``[L, C B, ...]``)."""
    return Obs(
        **{
            f.name: (
                getattr(obs, f.name) if f.name == "kind_mode" else getattr(obs, f.name)[:, idx]
            )
            for f in fields(Obs)
        }
    )


def chunk_obs(obs: Obs, chunk_len: int) -> Obs:
    return Obs(
        **{
            f.name: (
                getattr(obs, f.name)
                if f.name == "kind_mode"
                else to_chunks(getattr(obs, f.name), chunk_len)
            )
            for f in fields(Obs)
        }
    )


@dataclass
class Rollout:
    """One rollout, time first: ``T`` steps of ``B`` environments of ``N`` agents."""

    obs: Obs  # fields [T, B, ...]
    actions: torch.Tensor  # [T, B, N, n] raw Gaussian samples (before the velocity clip)
    logp: torch.Tensor  # [T, B, N]
    values: torch.Tensor  # [T, B, N] per-agent V(s_t) (MOMAPPO: the weighted vector critic)
    next_values: torch.Tensor  # [T, B, N] V of the observation after each step
    rewards: torch.Tensor  # [T, B, N]
    terminated: torch.Tensor  # [T, B] bool
    truncated: torch.Tensor  # [T, B] bool
    first: torch.Tensor  # [T, B] bool, step starts an episode (state reset before it)
    valid: torch.Tensor  # [T, B, N] bool, agent active at the step
    x_pi: torch.Tensor | None  # [T, B, N, F] policy state before each step
    x_v: torch.Tensor | None  # [T, B, N, F] value state before each step
