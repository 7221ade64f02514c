"""The greedy heuristic, the rollout / metrics helper and the CLI command."""

from __future__ import annotations

import pytest
import torch
from ctl_helpers import F64, make_env, single_thread  # noqa: F401  (autouse fixture)

from lgtc.control import NearestDemandHeuristic, run_episodes
from lgtc.control.commands import expert_command
from lgtc.control.rollout import batch_seeds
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


def test_run_episodes_metrics_and_determinism():
    cfg = EnvConfig(max_steps=30)
    h = NearestDemandHeuristic(cfg)
    a = run_episodes(cfg, h, episodes=5, seed=3, batch_size=2)
    b = run_episodes(cfg, h, episodes=5, seed=3, batch_size=2)
    for key in ("return_per_agent", "demand_satisfied", "collisions"):
        assert a[key] == b[key] and f"{key}_std" in a
        assert len(a["per_episode"][key]) == 5
    assert 0 <= a["demand_satisfied"] <= 1
    assert batch_seeds(3, 5, 2) == [(3, 2), (4, 2), (5, 1)]
    with pytest.raises(ValueError, match="episodes"):
        run_episodes(cfg, h, episodes=0)
    with pytest.raises(ValueError, match="batch_size"):
        run_episodes(cfg, h, episodes=2, batch_size=0)
    with pytest.raises(ValueError, match="policy"):
        run_episodes(cfg, "expert", episodes=2)


def test_expert_command_runs_both_policies(capsys):
    out = expert_command(n_agents=6, n_consumers=3, episodes=2, batch_size=2)
    assert set(out) >= {"expert", "heuristic", "config"}
    assert out["expert"]["episodes"] == 2
    assert "demand satisfied" in capsys.readouterr().out
    with pytest.raises(ValueError, match="episodes"):
        expert_command(episodes=0)
