"""Rollout storage for recurrent IPPO, and its split into BPTT sequence chunks.

Recurrent state (documented choice): during the rollout the LGTC team states of the policy
and of the value network are stored *before* each step. The update re-runs each network over
chunks of ``chunk_len`` consecutive steps of one environment, starting from the stored state
at the chunk's first step (detached), with backpropagation through time inside the chunk and
the state reset to ``x(0)`` where an episode starts inside a chunk. This is the stored-state
scheme of recurrent PPO: the start-of-chunk states are slightly stale after the first epoch,
which PPO's clipping tolerates; longer chunks reduce the staleness at a higher cost.

A rollout is collected one ``Step`` at a time and stacked once (``Rollout.stack``). The
tensors of a ``Rollout`` move together: ``map`` applies one function to all of them (the
observation's fields included), ``chunks`` cuts the time axis into sequences and ``select``
picks sequences.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import torch

from lgtc.env.obs import Obs


def to_chunks(x: torch.Tensor, chunk_len: int) -> torch.Tensor:
    """``[T, B, ...] -> [L, C * B, ...]`` with ``T = C L``; sequence ``c * B + b`` is chunk ``c``
    of environment ``b``."""
    T, B = x.shape[:2]
    C = T // chunk_len
    y = x.reshape(C, chunk_len, B, *x.shape[2:])  # [C, L, B, ...]
    return y.transpose(0, 1).reshape(chunk_len, C * B, *x.shape[2:])


@dataclass(frozen=True)
class Step:
    """One batched step of a rollout, what ``Rollout`` stacks (the same fields without the
    time axis, and ``final_values`` in place of ``next_values``)."""

    obs: Obs  # the observation acted on
    x_pi: torch.Tensor  # [B, N, F] policy state before the step
    x_v: torch.Tensor  # [B, N, F] value state before the step
    first: torch.Tensor  # [B] bool, the step starts an episode
    actions: torch.Tensor  # [B, N, n]
    logp: torch.Tensor  # [B, N]
    values: torch.Tensor  # [B, N] V(s_t)
    rewards: torch.Tensor  # [B, N]
    terminated: torch.Tensor  # [B] bool
    truncated: torch.Tensor  # [B] bool
    final_values: torch.Tensor  # [B, N] V of the episode's last observation where it ended, else 0
    teacher: torch.Tensor | None = None  # [B, N] long
    teacher_action: torch.Tensor | None = None  # [B, N, n]
    after_event: torch.Tensor | None = None  # [B] bool, the episode's event has happened


@dataclass(frozen=True)
class Rollout:
    """One rollout, time first: ``T`` steps of ``B`` environments of ``N`` agents (after
    ``chunks``: ``L`` steps of ``C B`` sequences)."""

    obs: Obs  # fields [T, B, ...]
    actions: torch.Tensor  # [T, B, N, n] raw Gaussian samples (before the velocity clip)
    logp: torch.Tensor  # [T, B, N]
    values: torch.Tensor  # [T, B, N] per-agent V(s_t) (MOMAPPO: the weighted vector critic)
    next_values: torch.Tensor  # [T, B, N] V of the observation after each step
    rewards: torch.Tensor  # [T, B, N] the rewards learned from (the method's own or the team's)
    terminated: torch.Tensor  # [T, B] bool
    truncated: torch.Tensor  # [T, B] bool
    first: torch.Tensor  # [T, B] bool, step starts an episode (state reset before it)
    valid: torch.Tensor  # [T, B, N] bool, agent active at the step
    x_pi: torch.Tensor  # [T, B, N, F] policy state before each step
    x_v: torch.Tensor  # [T, B, N, F] value state before each step
    teacher: torch.Tensor | None = None  # [T, B, N] long, the teacher's consumer (-1: none)
    teacher_action: torch.Tensor | None = None  # [T, B, N, n] the expert's velocity
    after_event: torch.Tensor | None = None  # [T, B] bool (``PPOConfig.imitation_event_extra``)
    advantages: torch.Tensor | None = None  # [T, B, N] once computed (``PPOTrainer.update``)
    returns: torch.Tensor | None = None  # [T, B, N] value targets, likewise

    @classmethod
    def stack(cls, steps: Sequence[Step], last_values: torch.Tensor) -> Rollout:
        """The rollout of ``steps`` (time first). ``next_values`` is V of the next step's
        observation, ``last_values [B, N]`` after the last step, and the step's own
        ``final_values`` where an episode ended (terminated or truncated: the value the
        return of a truncated episode bootstraps from; ``lgtc.algos.returns.gae`` drops it
        for a terminated one)."""

        def st(name: str) -> torch.Tensor:
            return torch.stack([getattr(s, name) for s in steps])

        def labels(name: str) -> torch.Tensor | None:
            return None if getattr(steps[0], name) is None else st(name)

        values, term, trunc = st("values"), st("terminated"), st("truncated")
        done = (term | trunc).unsqueeze(-1)  # [T, B, 1]
        nxt = torch.cat([values[1:], last_values.unsqueeze(0)])
        obs = Obs.stack([s.obs for s in steps])
        return cls(
            obs=obs, actions=st("actions"), logp=st("logp"), values=values,
            next_values=torch.where(done, st("final_values"), nxt), rewards=st("rewards"),
            terminated=term, truncated=trunc, first=st("first"), valid=obs.active,
            x_pi=st("x_pi"), x_v=st("x_v"), teacher=labels("teacher"),
            teacher_action=labels("teacher_action"), after_event=labels("after_event"),
        )  # fmt: skip

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> Rollout:
        """``fn`` applied to every tensor (those of ``obs`` too; ``None`` stays ``None``)."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v.map(fn) if isinstance(v, Obs) else (None if v is None else fn(v))
        return Rollout(**kw)

    def chunks(self, chunk_len: int) -> Rollout:
        """The rollout as ``C B`` sequences of ``chunk_len`` steps (``to_chunks``)."""
        return self.map(lambda t: to_chunks(t, chunk_len))

    def select(self, idx: torch.Tensor) -> Rollout:
        """Sequences ``idx`` of a chunked rollout (its second dimension)."""
        return self.map(lambda t: t[:, idx])

    @property
    def n_seqs(self) -> int:
        """Sequences (the second dimension: environments, or chunks after ``chunks``)."""
        return self.first.shape[1]
