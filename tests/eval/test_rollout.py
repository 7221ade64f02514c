"""The one episode loop (``run_episodes`` / ``run_steps``): metrics, seeding, hooks, and the
``expert`` command built on it."""

from __future__ import annotations

import pytest
import torch

from lgtc.control import Expert, NearestDemandHeuristic
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.scenario import sample_scene
from lgtc.eval.commands import expert_command
from lgtc.eval.rollout import Step, batch_seeds, run_episodes, run_steps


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


def test_hooks_see_every_reset_and_step():
    cfg = EnvConfig(max_steps=7)
    resets, steps = [], []

    def on_reset(env: ResourceEnv) -> None:
        resets.append((env.B, env.pos.clone()))

    def on_step(s: Step) -> None:
        assert int(s.env.steps[0]) == s.t + 1 and s.action.shape == (s.env.B, cfg.n_agents, 2)
        steps.append(s.reward.double().mean(-1))

    h = NearestDemandHeuristic(cfg)
    out = run_episodes(cfg, h, episodes=5, seed=3, batch_size=2, on_reset=on_reset, on_step=on_step)
    assert [b for b, _ in resets] == [2, 2, 1] and len(steps) == 3 * cfg.max_steps
    # the hook saw the rewards that make the returns (sum over steps, mean over agents)
    per_batch = [torch.stack(steps[7 * k : 7 * (k + 1)]).sum(0) for k in range(3)]
    assert torch.cat(per_batch).tolist() == pytest.approx(out["per_episode"]["return_per_agent"])
    # batch k starts from the scene of ResourceEnv(seed=seed + k)
    assert torch.equal(resets[1][1], ResourceEnv(cfg, batch_size=2, seed=4).pos)
    assert run_episodes(cfg, h, episodes=2, seed=3, batch_size=2, steps=3)["steps"] == 3
    with pytest.raises(ValueError, match="steps"):
        run_episodes(cfg, h, episodes=2, steps=8)


def test_on_reset_may_start_from_a_given_scene():
    cfg = EnvConfig(max_steps=5)
    scene = sample_scene(cfg, 1, torch.Generator().manual_seed(77))
    seen = []

    def on_reset(env: ResourceEnv) -> None:
        env.set_scene(scene)

    def on_step(s: Step) -> None:
        if s.t == 0:
            seen.append(s.obs.agent_pos.clone())

    run_episodes(cfg, Expert(cfg), 1, 0, 1, on_reset=on_reset, on_step=on_step)
    assert torch.equal(seen[0], scene.agent_pos.float())  # the policy acted on the given scene


def test_run_steps_continues_from_the_current_state():
    cfg = EnvConfig(max_steps=10)
    env = ResourceEnv(cfg, batch_size=3, seed=1)
    ret, coll, info = run_steps(env, Expert(cfg), 4)
    assert int(env.steps[0]) == 4 and ret.shape == (3, cfg.n_agents) and coll.shape == (3,)
    run_steps(env, Expert(cfg), 6)
    assert int(env.steps[0]) == 10 and "demand_satisfied" in info
