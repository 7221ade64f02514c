"""The rollout's tensors move together: ``map``, ``chunks`` and ``select``."""

from __future__ import annotations

from dataclasses import fields

import torch

from lgtc.algos.buffer import Rollout, to_chunks
from lgtc.env import EnvConfig, Obs, ResourceEnv

T, B, N = 8, 3, 4


def rollout() -> Rollout:
    env = ResourceEnv(EnvConfig(n_agents=N, n_consumers=2), batch_size=B, seed=0)
    obs = Obs.stack([env.observe()] * T)
    obs = obs.map(lambda v: v + torch.arange(T).view(T, *[1] * (v.dim() - 1)).to(v.dtype))
    tb = torch.arange(T * B).view(T, B)  # value t * B + b marks (step, env)

    def per(*shape, dtype=torch.float32):
        return tb.view(T, B, *[1] * len(shape)).expand(T, B, *shape).to(dtype).clone()

    return Rollout(
        obs=obs, actions=per(N, 2), logp=per(N), values=per(N), next_values=per(N),
        rewards=per(N), terminated=per(dtype=torch.bool), truncated=per(dtype=torch.bool),
        first=per(dtype=torch.bool), valid=per(N, dtype=torch.bool), x_pi=per(N, 5),
        x_v=per(N, 0),
    )  # fmt: skip


def test_chunks_cut_every_tensor_the_same_way():
    ro = rollout()
    ch = ro.chunks(4)  # C = 2 chunks per env: sequence c * B + b is chunk c of env b
    assert ch.n_seqs == 2 * B and ch.advantages is None
    for c in range(2):
        for b in range(B):
            seq = c * B + b
            want = torch.tensor([(4 * c + j) * B + b for j in range(4)], dtype=torch.float32)
            assert torch.equal(ch.logp[:, seq, 0], want)
            assert torch.equal(ch.x_pi[:, seq, 0, 0], want)
            assert torch.equal(ch.obs.agent_pos[:, seq], ro.obs.agent_pos[4 * c : 4 * c + 4, b])
            assert torch.equal(ch.obs.S[:, seq], ro.obs.S[4 * c : 4 * c + 4, b])
    assert torch.equal(ch.obs.kind_mode, ro.obs.kind_mode)  # not batched: kept


def test_select_picks_sequences_of_every_tensor():
    ch = rollout().chunks(2)
    idx = torch.tensor([5, 0, 7])
    mb = ch.select(idx)
    for f in fields(Rollout):
        v, full = getattr(mb, f.name), getattr(ch, f.name)
        if isinstance(v, Obs):
            assert torch.equal(v.S, full.S[:, idx]) and torch.equal(v.active, full.active[:, idx])
        elif v is not None:
            assert torch.equal(v, full[:, idx]), f.name
    assert mb.x_v.shape == (2, 3, N, 0)


def test_to_chunks_is_the_layout_the_update_expects():
    x = torch.arange(6 * 2).view(6, 2)  # [T=6, B=2]
    assert to_chunks(x, 3).tolist() == [[0, 1, 6, 7], [2, 3, 8, 9], [4, 5, 10, 11]]
