"""``EnvConfig.observe_coverage`` (issue 21): each consumer broadcasts its initial demand and
the persistent supply present at it; the task itself is unchanged."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, Obs, ResourceEnv
from lgtc.env.config import PERSISTENT

COVERAGE = ("consumer_demand0", "consumer_supply")


def _rollout(cfg: EnvConfig, steps: int, seed: int = 3) -> list[tuple[Obs, torch.Tensor]]:
    env = ResourceEnv(cfg, batch_size=4, seed=seed)
    obs = env.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        # towards a random consumer, so that agents do sit inside areas
        goal = obs.consumer_pos[:, torch.randint(cfg.n_consumers, (cfg.n_agents,), generator=gen)]
        u = (goal - obs.agent_pos).clamp(-1.0, 1.0) * 0.7
        obs, r, *_ = env.step(u)
        out.append((obs, r))
    return out


def test_the_switch_adds_fields_and_changes_nothing_else():
    events = dict(event_kinds=("drain", "loss", "join", "demand"))
    plain = _rollout(EnvConfig(**events), 40)
    cov = _rollout(EnvConfig(**events, observe_coverage=True), 40)
    for (a, ra), (b, rb) in zip(plain, cov, strict=True):
        assert torch.equal(ra, rb) and torch.equal(a.agent_pos, b.agent_pos)
        assert torch.equal(a.consumer_demand, b.consumer_demand)
        assert all(getattr(a, n) is None and getattr(b, n) is not None for n in COVERAGE)
        assert a.consumer_present is None and b.consumer_present is None  # observe_presence


def test_present_supply_is_what_the_persistent_demand_is_missing():
    cfg = EnvConfig(observe_coverage=True)
    pers = torch.tensor([m == PERSISTENT for m in cfg.kind_modes], dtype=torch.float32)
    seen_inside = 0.0
    for obs, _ in _rollout(cfg, 60):
        de0, sp = obs.consumer_demand0, obs.consumer_supply
        assert (sp >= 0).all() and torch.equal(sp * (1 - pers), torch.zeros_like(sp))
        # the env's delivery: outstanding persistent demand = (de0 - supply at m)^+
        expect = (de0 - sp).clamp_min(0.0) * pers
        torch.testing.assert_close(obs.consumer_demand * pers, expect)
        seen_inside += float(sp.sum())
    assert seen_inside > 0  # the rollout did put persistent supply inside areas


def test_present_supply_counts_each_agent_at_its_nearest_consumer_only():
    env = ResourceEnv(EnvConfig(observe_coverage=True, n_agents=4), batch_size=1, seed=0)
    env.reset(seed=0)
    k = next(i for i, m in enumerate(env.cfg.kind_modes) if m == PERSISTENT)
    env.supply.zero_()
    env.supply[0, :, k] = torch.tensor([0.25, 0.5, 0.125, 1.0])
    env.pos[0] = env.consumer_pos[0, [0, 0, 1, 1]]  # two agents at consumer 0, two at 1
    env.active[0, 3] = False  # a disabled agent delivers nothing
    sp = env.observe().consumer_supply[0, :, k]
    assert sp.tolist() == [0.75, 0.125, 0.0, 0.0]


def test_bad_switch_is_refused():
    with pytest.raises(ValueError, match="observe_coverage"):
        EnvConfig(observe_coverage=1)
