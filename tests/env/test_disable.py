"""``ResourceEnv.disable``: an agent taken out of the game at once (the deployment runtime's
landed drone)."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv


def test_disabled_agent_stops_leaves_the_graph_and_is_reassigned():
    env = ResourceEnv(EnvConfig(n_agents=5, n_consumers=2), batch_size=2, seed=4)
    env.disable(1, torch.tensor([True, False]))
    assert env.active.tolist() == [[True, False, True, True, True], [True] * 5]
    assert env.assignment[0, 1] == -1 and env.assignment[1, 1] >= 0
    obs = env.observe()
    assert obs.S[0, :, 1].abs().sum() == 0 and obs.S[0, 1].abs().sum() == 0
    p0 = env.pos[0, 1].clone()
    _, reward, _, _, _ = env.step(0.5 * torch.ones(2, 5, 2) / 2**0.5)
    assert torch.equal(env.pos[0, 1], p0) and reward[0, 1] == 0
    env.disable(3)
    assert not env.active[:, 3].any()


def test_disable_refuses_a_bad_agent():
    env = ResourceEnv(EnvConfig(n_agents=4, n_consumers=2), seed=0)
    with pytest.raises(ValueError, match="agent"):
        env.disable(4)


def test_enable_undoes_disable_and_the_assignment_is_the_fresh_one():
    env = ResourceEnv(EnvConfig(n_agents=5, n_consumers=2), batch_size=2, seed=4)
    before = env.assignment.clone()
    env.disable(1)
    assert (env.assignment[:, 1] == -1).all()
    env.enable(1, torch.tensor([True, False]))
    assert env.active.tolist() == [[True] * 5, [True, False, True, True, True]]
    assert torch.equal(env.assignment[0], before[0])  # same state, same optimum
    assert env.assignment[1, 1] == -1
    obs = env.observe()
    assert (
        obs.S[0, 1].abs().sum() > 0
    )  # back in the graph (in this seeded scene it has neighbours within C)
    with pytest.raises(ValueError, match="agent"):
        env.enable(-1)
