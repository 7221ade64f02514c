"""Random drains (``EnvConfig.random_drain_prob``): at most one per episode, in the middle half
of it, of an agent that carries a persistent kind, which then lands; none without the option,
and the random stream of the scenes is then unchanged."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv


def test_one_drain_per_episode_in_the_middle_half_of_an_agent_that_lands():
    cfg = EnvConfig(discharging=True, random_drain_prob=1.0, max_steps=40)
    env = ResourceEnv(cfg, batch_size=16, seed=3)
    env.reset(seed=3)
    step0, agent0 = env.drain_step.clone(), env.drain_agent.clone()
    assert ((step0 >= 10) & (step0 < 30)).all()  # [T/4, 3T/4)
    pers = env._pers > 0
    b = torch.arange(16)
    assert ((env.supply[b, agent0] * pers).sum(-1) > 0).all()  # it carries a persistent kind
    landed = torch.zeros(16, dtype=torch.bool)
    for t in range(cfg.max_steps):
        _, _, _, _, info = env.step(torch.zeros(16, cfg.n_agents, 2))
        now = info["newly_disabled"][b, agent0]
        assert torch.equal(now, step0 == t)  # disabled on its drain step, and only then
        landed |= now
    assert landed.all() and (env.active.sum(-1) == cfg.n_agents - 1).all()


def test_probability_zero_draws_nothing_and_keeps_the_scenes():
    a = ResourceEnv(EnvConfig(), batch_size=8, seed=5)
    b = ResourceEnv(EnvConfig(discharging=True), batch_size=8, seed=5)
    a.reset(seed=5), b.reset(seed=5)
    assert (b.drain_step == -1).all()
    assert torch.equal(a.pos, b.pos) and torch.equal(a.supply, b.supply)


def test_some_episodes_have_no_drain_and_bad_values_are_refused():
    env = ResourceEnv(EnvConfig(discharging=True, random_drain_prob=0.5), batch_size=64, seed=0)
    env.reset(seed=0)
    frac = (env.drain_step >= 0).float().mean().item()
    assert 0.25 < frac < 0.75
    with pytest.raises(ValueError, match="random_drain_prob"):
        EnvConfig(random_drain_prob=0.5)  # needs discharging
    with pytest.raises(ValueError, match="random_drain_prob"):
        EnvConfig(discharging=True, random_drain_prob=1.5)
