"""The rollout's tensors move together: ``stack``, ``map``, ``chunks`` and ``select``."""

from __future__ import annotations

from dataclasses import fields

import torch

from lgtc.algos.buffer import Rollout, Step, to_chunks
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


def test_stack_puts_time_first_and_bootstraps_from_the_next_step_or_the_episode_end():
    env = ResourceEnv(EnvConfig(n_agents=N, n_consumers=2), batch_size=B, seed=0)
    steps, T3 = [], 3
    # env 0 ends its episode at step 1 (terminated), env 1 at step 2 (truncated)
    term = torch.tensor([[False] * B, [True, False, False], [False] * B])
    trunc = torch.tensor([[False] * B, [False] * B, [False, True, False]])
    for t in range(T3):
        v = torch.full((B, N), 10.0 * t)
        steps.append(
            Step(
                obs=env.observe(), x_pi=torch.full((B, N, 5), float(t)), x_v=torch.zeros(B, N, 0),
                first=torch.tensor([t == 0] * B), actions=torch.full((B, N, 2), float(t)),
                logp=v - 1, values=v, rewards=v + 1, terminated=term[t], truncated=trunc[t],
                final_values=torch.full((B, N), -7.0) * (term[t] | trunc[t]).unsqueeze(-1),
                teacher=torch.full((B, N), t), teacher_action=None,
            )
        )  # fmt: skip
    last = torch.full((B, N), 99.0)
    ro = Rollout.stack(steps, last)
    assert ro.values.shape == (T3, B, N) and ro.x_pi.shape == (T3, B, N, 5)
    assert torch.equal(ro.teacher[:, 0, 0], torch.tensor([0, 1, 2]))
    assert ro.teacher_action is None and ro.advantages is None
    assert torch.equal(ro.terminated, term) and torch.equal(ro.truncated, trunc)
    assert torch.equal(ro.valid, ro.obs.active) and ro.obs.agent_pos.shape[:2] == (T3, B)
    # next value: V of the next step, the last one from ``last``; where the episode ended,
    # the value of its final observation (the reset's would belong to the next episode)
    want = torch.tensor([[10.0, 10.0, 10.0], [-7.0, 20.0, 20.0], [99.0, -7.0, 99.0]])
    assert torch.equal(ro.next_values[..., 0], want)
    assert torch.equal(ro.next_values, ro.next_values[..., :1].expand(T3, B, N))
