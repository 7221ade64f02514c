"""``Obs`` moves as one record: ``map``, ``stack``, ``index``, ``to``."""

from __future__ import annotations

from dataclasses import fields

import torch

from lgtc.env import EnvConfig, Obs, ResourceEnv
from lgtc.env.obs import BATCHED_FIELDS, OPTIONAL_FIELDS


def test_map_applies_to_every_batched_field_and_keeps_the_kind_modes():
    obs = ResourceEnv(EnvConfig(), batch_size=3, seed=0).observe()
    # (neighbors: S in another form, mapped with it; tests/models/test_obs_lists.py)
    assert set(BATCHED_FIELDS) | set(OPTIONAL_FIELDS) == {f.name for f in fields(Obs)} - {
        "kind_mode",
        "neighbors",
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


def test_step_observation_reuses_its_distances_exactly():
    """``step`` passes its agent-agent distances to ``observe`` (issue 22): the positions do
    not move in between (reassignment, rewards), so ``S`` is a fresh ``observe()``'s, with
    mid-episode events, discharging agents and the neighbour cap on."""
    cfg = EnvConfig(
        n_agents=40,
        n_consumers=10,
        comm_radius=0.6,
        comm_max_neighbors=5,
        discharging=True,
        discharge_rate=0.5,
        event_kinds=("drain", "loss", "join", "demand"),
    )
    env = ResourceEnv(cfg, batch_size=3, seed=0)
    g = torch.Generator().manual_seed(0)
    for _ in range(12):
        obs = env.step((torch.rand(3, 40, 2, generator=g) * 2 - 1) * 0.7)[0]
        assert torch.equal(obs.agent_pos, env.pos)
        assert torch.equal(obs.S, env.observe().S)
