"""The greedy heuristic: where it sends agents, and that it stays on a persistent demand."""

from __future__ import annotations

import pytest
import torch
from ctl_helpers import F64, make_env

from lgtc.control import NearestDemandHeuristic
from lgtc.env import EnvConfig
from lgtc.env.scenario import Scene

CFG = EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, modes=(0, 1), kinds_per_consumer=1)


def two_consumer_scene(agent_pos, supply) -> Scene:
    # Consumer 0 at (0.5, 0) wants kind 0; consumer 1 at (-0.5, 0) wants kind 1.
    return Scene(
        torch.tensor([agent_pos], dtype=F64),
        torch.tensor([supply], dtype=F64),
        torch.tensor([[[0.5, 0.0], [-0.5, 0.0]]], dtype=F64),
        torch.tensor([[[0.6, 0.0], [0.0, 0.8]]], dtype=F64),
        torch.full((1, 2), 0.15, dtype=F64),
    )


def test_heuristic_goes_to_the_nearest_consumer_that_wants_its_kind():
    sc = two_consumer_scene(
        [[-0.4, 0.0], [0.4, 0.0], [0.0, 0.9]], [[0.5, 0.0], [0.0, 0.5], [0.0, 0.0]]
    )
    env = make_env(CFG, sc)
    h = NearestDemandHeuristic(CFG)
    target, has = h.targets(env, env.observe())
    assert target[0].tolist()[:2] == [0, 1]  # not the nearest consumer: the matching one
    assert has[0].tolist() == [True, True, False]  # agent 2 carries nothing: it stays
    u = h(env, env.observe())
    assert torch.equal(u[0, 2], torch.zeros(2, dtype=F64))
    assert (u.norm(dim=-1) <= CFG.v_max + 1e-12).all()


def test_heuristic_stays_on_a_persistent_demand_it_covers():
    # Agent 1 sits inside consumer 1 and covers all of its persistent demand.
    sc = two_consumer_scene(
        [[-0.4, 0.5], [-0.5, 0.05], [0.0, 0.9]], [[0.5, 0.0], [0.0, 0.8], [0.0, 0.0]]
    )
    env = make_env(CFG, sc)
    assert float(env.outstanding[0, 1, 1]) == pytest.approx(0.0)
    h = NearestDemandHeuristic(CFG)
    for _ in range(30):
        env.step(h(env, env.observe()))
    assert float(env.outstanding[0, 1, 1]) == pytest.approx(0.0)  # it did not leave
    assert float(env.remaining[0, 0, 0]) == pytest.approx(0.1)  # agent 0 delivered 0.5
