"""``Obs`` moves as one record: ``map``, ``stack``, ``index``, ``to``."""

from __future__ import annotations

from dataclasses import fields

import torch

from lgtc.env import EnvConfig, Obs, ResourceEnv
from lgtc.env.obs import BATCHED_FIELDS, OPTIONAL_FIELDS


def test_map_applies_to_every_batched_field_and_keeps_the_kind_modes():
    obs = ResourceEnv(EnvConfig(), batch_size=3, seed=0).observe()
    assert set(BATCHED_FIELDS) | set(OPTIONAL_FIELDS) == {f.name for f in fields(Obs)} - {
        "kind_mode"
    }
    assert all(getattr(obs, name) is None for name in OPTIONAL_FIELDS)  # the default task
    doubled = obs.map(lambda v: torch.cat([v, v]))
    for name in BATCHED_FIELDS:
        assert getattr(doubled, name).shape[0] == 6, name
    assert doubled.kind_mode is obs.kind_mode


def test_stack_index_and_to():
    env = ResourceEnv(EnvConfig(), batch_size=3, seed=0)
    a = env.observe()
    env.step(torch.zeros(3, env.cfg.n_agents, 2))
    b = env.observe()
    seq = Obs.stack([a, b])
    assert seq.agent_pos.shape == (2, 3, env.cfg.n_agents, 2)
    assert torch.equal(seq.S[1], b.S) and torch.equal(seq.kind_mode, a.kind_mode)
    one = b.index(1)
    assert one.batch_size == 1 and torch.equal(one.consumer_demand[0], b.consumer_demand[1])
    assert torch.equal(b.index(torch.tensor([2, 0])).active, b.active[[2, 0]])
    moved = b.to("cpu")
    assert all(torch.equal(getattr(moved, n), getattr(b, n)) for n in BATCHED_FIELDS)
    assert all(getattr(moved, n) is None and getattr(seq, n) is None for n in OPTIONAL_FIELDS)
