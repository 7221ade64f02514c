"""``EnvConfig.observe_presence`` (issue 21): each consumer broadcasts how many active agents
are inside its area; the task itself is unchanged."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.delivery import at_consumer
from lgtc.env.graph import pairwise_dist
from lgtc.env.obs import Obs


def test_the_switch_adds_the_count_and_changes_nothing_else():
    events = dict(event_kinds=("drain", "loss", "join", "demand"), event_prob=1.0)
    envs = [ResourceEnv(EnvConfig(**events, observe_presence=p), batch_size=4, seed=3)
            for p in (False, True)]  # fmt: skip
    obs = [e.reset(seed=3) for e in envs]
    gen = torch.Generator().manual_seed(3)
    seen = 0.0
    for _ in range(60):
        goal = obs[0].consumer_pos[:, torch.randint(4, (10,), generator=gen)]
        u = (goal - obs[0].agent_pos).clamp(-1.0, 1.0) * 0.7
        (a, ra, *_), (b, rb, *_) = (e.step(u) for e in envs)
        assert torch.equal(ra, rb) and torch.equal(a.agent_pos, b.agent_pos)
        assert a.consumer_present is None and b.consumer_demand0 is None
        # the count is the env's own at_consumer rule over the active agents
        at = at_consumer(pairwise_dist(b.agent_pos, b.consumer_pos), b.consumer_radius, b.active)
        assert torch.equal(b.consumer_present, at.sum(1).to(b.consumer_present.dtype))
        seen += float(b.consumer_present.sum())
        obs = [a, b]
    assert seen > 0  # agents did sit inside areas


def test_the_count_excludes_disabled_agents_and_takes_the_nearest_area():
    env = ResourceEnv(EnvConfig(observe_presence=True, n_agents=4), batch_size=1, seed=0)
    env.reset(seed=0)
    env.pos[0] = env.consumer_pos[0, [0, 0, 1, 1]]  # two agents at consumer 0, two at 1
    env.active[0, 3] = False  # a disabled agent holds nothing
    assert env.observe().consumer_present[0].tolist() == [2.0, 1.0, 0.0, 0.0]
    # the count travels with the observation's batch operations
    o = env.observe()
    assert Obs.stack([o, o]).consumer_present.shape == (2, 1, 4)
    assert o.index(0).consumer_present.shape == (1, 4)


def test_bad_switch_is_refused():
    with pytest.raises(ValueError, match="observe_presence"):
        EnvConfig(observe_presence=1)
