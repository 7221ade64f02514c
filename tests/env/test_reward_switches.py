"""The departures from the paper's reward as switches: rw_g's per-agent share ('own') and the
observable target of rw_id ('nearest')."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from env_scenes import act, make_env, scene
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.config import RewardConfig


def _with(cfg: EnvConfig, **reward) -> EnvConfig:
    return dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, **reward))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1))
def test_own_shares_sum_to_the_team_reduction(seed: int) -> None:
    """Under 'own', the agents' rw_g add up to the team's demand reduction, step by step, and
    every other term is the same as under 'team'. (Without discharging: an agent disabled on
    a step gets no reward, so its share of that step is not paid.)"""
    base = EnvConfig(n_agents=6, n_consumers=3, max_steps=40, consumer_radius=0.4)
    envs = [
        ResourceEnv(_with(base, global_share=s), batch_size=3, seed=seed) for s in ("team", "own")
    ]
    for e in envs:
        e.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(base.max_steps):
        u = torch.randn(3, 6, 2, generator=gen).clamp(-0.7, 0.7)
        (_, _, _, _, team), (_, _, _, _, own) = (e.step(u) for e in envs)
        reduction = team["terms"]["rw_g"].max(-1).values  # the same for every active agent
        assert torch.allclose(own["terms"]["rw_g"].sum(-1), reduction, atol=1e-5)
        for k, v in team["terms"].items():
            if k != "rw_g":
                assert torch.equal(v, own["terms"][k]), k


def test_own_share_of_a_persistent_arrival_and_departure() -> None:
    """An agent bringing 0.3 of a persistent kind gets +0.3 on arrival, -0.3 on leaving; the
    other agent gets nothing."""
    cfg = _with(
        EnvConfig(n_agents=2, n_consumers=1, n_kinds=2, modes=(0, 1), kinds_per_agent=1),
        global_share="own",
    )
    sc = scene(
        [[0.17, 0.0], [0.9, 0.9]], [[0.0, 0.3], [0.4, 0.0]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env = make_env(cfg, sc)
    _, _, _, _, info = env.step(act([-1.0, 0.0], [0.0, 0.0]))  # 0.17 -> 0.12: inside
    assert info["terms"]["rw_g"][0].tolist() == pytest.approx([0.3, 0.0])
    _, _, _, _, info = env.step(act([0.0, 0.0], [0.0, 0.0]))  # stays: no change
    assert info["terms"]["rw_g"][0].tolist() == pytest.approx([0.0, 0.0])
    _, _, _, _, info = env.step(act([1.0, 0.0], [0.0, 0.0]))  # 0.12 -> 0.17: outside
    assert info["terms"]["rw_g"][0].tolist() == pytest.approx([-0.3, 0.0])


def test_nearest_target_is_the_heuristics_choice() -> None:
    """With assign_target='nearest', rw_id rewards progress towards exactly the consumer the
    greedy heuristic heads for (observed before the step)."""
    cfg = _with(EnvConfig(), assign_target="nearest", g_assign_inside=1e-9)
    env = ResourceEnv(cfg, batch_size=8, seed=3)
    obs = env.reset(seed=3)
    heur = NearestDemandHeuristic(cfg)
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        target, has = heur.targets(env, obs)
        goal = obs.consumer_pos.gather(1, target.unsqueeze(-1).expand(-1, -1, 2))
        radius = obs.consumer_radius.gather(1, target)
        u = torch.randn(8, 10, 2, generator=gen).clamp(-0.7, 0.7)
        pos0 = obs.agent_pos
        obs, _, _, _, info = env.step(u)
        d0 = (pos0 - goal).pow(2).sum(-1)
        d1 = (obs.agent_pos - goal).pow(2).sum(-1)
        inside = d1.sqrt() <= radius
        want = torch.where(inside, torch.full_like(d1, 1e-9), d0 - d1) * (has & obs.active)
        assert torch.allclose(info["terms"]["rw_id"], want, atol=1e-6)


def test_bad_switch_values_name_the_field() -> None:
    with pytest.raises(ValueError, match="assign_target"):
        RewardConfig(assign_target="miqp")
    with pytest.raises(ValueError, match="global_share"):
        RewardConfig(global_share="mine")


def test_squared_shape_pays_the_first_units_more_and_telescopes() -> None:
    """'squared' rw_g: an arrival bringing 0.3 to a persistent demand of 0.5 pays
    (0.5^2 - 0.2^2) / 0.5 = 0.42 (linear: 0.3), leaving costs it back; serving the whole
    demand pays de0 = 0.5 in total, the linear total."""
    cfg = _with(
        EnvConfig(n_agents=2, n_consumers=1, n_kinds=2, modes=(0, 1), kinds_per_agent=1),
        global_shape="squared",
    )
    sc = scene(
        [[0.17, 0.0], [0.9, 0.9]], [[0.0, 0.3], [0.4, 0.0]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env = make_env(cfg, sc)
    _, _, _, _, info = env.step(act([-1.0, 0.0], [0.0, 0.0]))  # 0.17 -> 0.12: inside
    assert info["terms"]["rw_g"][0].tolist() == pytest.approx([0.42, 0.42])
    _, _, _, _, info = env.step(act([1.0, 0.0], [0.0, 0.0]))  # 0.12 -> 0.17: leaves
    assert info["terms"]["rw_g"][0].tolist() == pytest.approx([-0.42, -0.42])
    lin = _with(cfg, global_shape="linear")
    full = scene(
        [[0.17, 0.0], [0.9, 0.9]], [[0.0, 0.5], [0.4, 0.0]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    paid = []
    for c in (cfg, lin):
        env = make_env(c, full)
        _, _, _, _, info = env.step(act([-1.0, 0.0], [0.0, 0.0]))
        paid.append(info["terms"]["rw_g"][0, 0].item())
    assert paid == pytest.approx([0.5, 0.5])


def test_squared_shape_is_validated() -> None:
    with pytest.raises(ValueError, match="global_shape"):
        RewardConfig(global_shape="cubic")
    with pytest.raises(ValueError, match="global_share='team'"):
        RewardConfig(global_shape="squared", global_share="own")


def test_share_present_pays_for_an_agent_parked_at_a_consumer_that_needs_one() -> None:
    """'share_present' rw_s: an empty agent inside a consumer with persistent demand makes it
    fine (Eq. QP's coverage), the paper's rule does not (nobody releases there)."""
    base = EnvConfig(n_agents=2, n_consumers=2, n_kinds=2, modes=(0, 1), kinds_per_agent=1)
    sc = scene(
        [[0.0, 0.0], [0.9, 0.9]],
        [[0.0, 0.0], [0.0, 0.3]],
        [[0.0, 0.0], [-0.8, -0.8]],
        [[0.0, 0.5], [0.0, 0.4]],
        [0.15, 0.15],
    )
    cases = [(r, e, d) for r, e in (("share_present", 0.5), ("all_releasing", 0.0))
             for d in ("dense", "sparse")]  # fmt: skip
    for rule, expect, delivery in cases:
        env = make_env(_with(base, sync_rule=rule, g_sync=1.0), sc)
        env.delivery = delivery
        _, _, _, _, info = env.step(act([0.0, 0.0], [0.0, 0.0]))
        # agent 0 (empty) sits at consumer 0; consumer 1 (wants kind 1) has nobody
        assert info["terms"]["rw_s"][0].tolist() == pytest.approx([expect, expect])
    with pytest.raises(ValueError, match="sync_rule"):
        RewardConfig(sync_rule="any")


def test_split_present_credits_each_held_consumer_to_the_agents_inside() -> None:
    """'split_present' rw_s: a consumer with outstanding demand pays g_sync, split among the
    active agents inside it (empty ones too); a consumer that needs nothing pays nobody, nor
    does an agent outside every area; the dense and sparse delivery give the same terms."""
    base = EnvConfig(n_agents=4, n_consumers=2, n_kinds=2, modes=(0, 1), kinds_per_agent=1)
    demand = [[0.0, 0.5], [0.0, 0.0]]  # consumer 0 wants kind 1, consumer 1 nothing
    consumers = [[0.0, 0.0], [-0.8, -0.8]]
    supply = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
    two_in = [[0.05, 0.0], [-0.05, 0.0], [-0.8, -0.8], [0.9, 0.9]]
    one_in = [[0.05, 0.0], [0.5, 0.5], [-0.8, -0.8], [0.9, 0.9]]
    for pos, expect in ((two_in, [0.5, 0.5, 0.0, 0.0]), (one_in, [1.0, 0.0, 0.0, 0.0])):
        for delivery in ("dense", "sparse"):
            sc = scene(pos, supply, consumers, demand, [0.15, 0.15])
            env = make_env(_with(base, sync_rule="split_present", g_sync=1.0), sc)
            env.delivery = delivery
            _, _, _, _, info = env.step(act(*([0.0, 0.0] for _ in range(4))))
            assert info["terms"]["rw_s"][0].tolist() == pytest.approx(expect), delivery
