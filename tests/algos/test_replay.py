"""Replay buffer: returns what was stored, ring overwrite, exact state, truncation handling."""

from __future__ import annotations

from dataclasses import fields

import pytest
import torch

from lgtc.algos.registry import team_reward
from lgtc.algos.replay import ReplayBuffer
from lgtc.algos.sac import td_target
from lgtc.env import EnvConfig, Obs, ResourceEnv

CFG = EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=3, kinds_per_consumer=1)


def _collect(env: ResourceEnv, steps: int, gen: torch.Generator):
    """Random transitions of the batched env, as (obs, u, r, next_obs, term, trunc) tuples."""
    out, obs = [], env.observe()
    for _ in range(steps):
        u = 0.5 * torch.rand(env.B, CFG.n_agents, CFG.dim, generator=gen) - 0.25
        nxt, r, term, trunc, _ = env.step(u)
        out.append((obs, u, team_reward(r), nxt, term, trunc))
        obs = env.reset_where(term | trunc) if (term | trunc).any() else nxt
    return out


def _obs_equal(a: Obs, b: Obs) -> bool:
    def same(u, v) -> bool:
        return (u is None and v is None) or torch.equal(u, v)

    return all(same(getattr(a, f.name), getattr(b, f.name)) for f in fields(Obs))


def test_buffer_returns_exactly_what_was_stored_and_overwrites_the_oldest():
    env = ResourceEnv(CFG, batch_size=2, seed=0)
    data = _collect(env, 5, torch.Generator().manual_seed(0))  # 10 transitions
    buf = ReplayBuffer(6, env.observe(), CFG.dim)
    for t in data:
        buf.add(*t)
    assert len(buf) == 6 and buf.ptr == 10 % 6
    # rows hold transitions 4..9 (step t, env b is transition 2 t + b), oldest overwritten
    for row in range(6):
        k = next(j for j in range(4, 10) if j % 6 == row)
        obs, u, r, nxt, term, trunc = data[k // 2]
        b = k % 2
        got = buf.get(torch.tensor([row]))
        assert _obs_equal(got.obs, obs.index(b)) and _obs_equal(got.next_obs, nxt.index(b))
        assert torch.equal(got.actions, u[b : b + 1]) and torch.equal(got.reward, r[b : b + 1])
        assert torch.equal(got.terminated, term[b : b + 1])
        assert torch.equal(got.truncated, trunc[b : b + 1])
        assert torch.equal(got.valid, obs.active[b : b + 1])


def test_sampling_is_uniform_seeded_and_survives_a_state_round_trip():
    env = ResourceEnv(CFG, batch_size=2, seed=1)
    buf = ReplayBuffer(8, env.observe(), CFG.dim)
    for t in _collect(env, 3, torch.Generator().manual_seed(1)):
        buf.add(*t)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    a, b = buf.sample(64, g1), buf.sample(64, g2)
    assert torch.equal(a.actions, b.actions)
    rows = {tuple(x.flatten().tolist()) for x in buf.store["actions"][:6]}
    assert {tuple(x.flatten().tolist()) for x in a.actions} == rows  # every filled row, no other
    copy = ReplayBuffer(8, env.observe(), CFG.dim)
    copy.load_state_tensors(buf.state_tensors())
    assert (copy.ptr, copy.size) == (buf.ptr, buf.size)
    assert all(torch.equal(copy.store[k], buf.store[k]) for k in buf.store)
    assert torch.equal(copy.sample(32, g1).reward, buf.sample(32, g2).reward)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(4, env.observe(), CFG.dim).load_state_tensors(buf.state_tensors())


def test_truncation_bootstraps_from_the_stored_next_obs_and_termination_does_not():
    env = ResourceEnv(CFG, batch_size=2, seed=2)
    data = _collect(env, CFG.max_steps, torch.Generator().manual_seed(2))
    buf = ReplayBuffer(16, env.observe(), CFG.dim)
    for t in data:
        buf.add(*t)
    last = buf.get(torch.tensor([4, 5]))  # the step that hit max_steps
    assert last.truncated.all() and not last.terminated.any()
    # the next observation is the final state of the episode, not the reset one
    assert _obs_equal(last.next_obs, data[-1][3])
    assert not torch.equal(last.next_obs.agent_pos, env.observe().agent_pos)
    v_next, logp = torch.tensor([2.0, 3.0]), torch.tensor([1.0, -1.0])
    y = td_target(last.reward, last.terminated, v_next, logp, 0.9, 0.5)
    assert torch.allclose(y, last.reward + 0.9 * (v_next - 0.5 * logp))
    y_term = td_target(last.reward, torch.ones(2, dtype=torch.bool), v_next, logp, 0.9, 0.5)
    assert torch.equal(y_term, last.reward)


def test_team_reward_and_shape_errors():
    r = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, -3.0]])
    assert torch.equal(team_reward(r), torch.tensor([2.0, -1.0]))
    env = ResourceEnv(CFG, batch_size=2, seed=0)
    obs = env.observe()
    buf = ReplayBuffer(4, obs, CFG.dim)
    u = torch.zeros(2, 3, 2)
    f = torch.zeros(2, dtype=torch.bool)
    with pytest.raises(ValueError, match="team reward"):
        buf.add(obs, u, r, obs, f, f)
    with pytest.raises(ValueError, match="actions"):
        buf.add(obs, u[:, :2], r.mean(-1), obs, f, f)
    with pytest.raises(RuntimeError, match="empty"):
        buf.sample(1, torch.Generator())
