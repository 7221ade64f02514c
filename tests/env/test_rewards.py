"""Each reward term of docs/semantics.md §2 on hand-built scenes whose values were computed by
hand."""

from __future__ import annotations

from dataclasses import replace

import pytest
from env_scenes import act, make_env, scene

from lgtc.env import TERMS, EnvConfig, RewardConfig

CFG = EnvConfig(n_agents=2, n_consumers=1, n_kinds=2, modes=(0, 1), kinds_per_agent=1)


def terms_after(cfg, sc, *actions):
    env = make_env(cfg, sc)
    _, reward, _, _, info = env.step(act(*actions))
    return env, reward, {k: v[0].tolist() for k, v in info["terms"].items()}


def test_approach_and_persistent_delivery():
    # Agent 0 (instantaneous kind 0) approaches from x=0.5; agent 1 (persistent kind 1,
    # 0.3) sits inside the consumer (demand [0.6, 0.5]) and keeps delivering.
    sc = scene(
        [[0.5, 0.0], [0.12, 0.0]], [[0.4, 0.0], [0.0, 0.3]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env, reward, t = terms_after(CFG, sc, [-1.0, 0.0], [0.0, 0.0])
    assert t["rw_id"] == pytest.approx([0.25 - 0.45**2, 0.02])  # progress; gamma_id inside
    assert t["rw_is"] == pytest.approx([0.0, 0.02])
    assert t["rw_im"] == pytest.approx([0.0, 0.0])
    assert t["rw_rc"] == pytest.approx([0.0, 0.0])
    assert t["rw_g"] == pytest.approx([0.0, 0.0])  # persistent outstanding stays 0.5 - 0.3
    assert t["rw_s"] == pytest.approx([0.02, 0.02])  # the only consumer has a releasing agent
    assert t["rw_ij"] == pytest.approx([0.0, 0.0])
    assert t["rw_b"] == pytest.approx([0.0, 0.0])
    assert reward[0].tolist() == pytest.approx([sum(t[k][i] for k in TERMS) for i in range(2)])
    assert env.outstanding[0, 0].tolist() == pytest.approx([0.6, 0.2])


def test_partial_instantaneous_release():
    sc = scene(
        [[0.19, 0.0], [0.9, 0.9]], [[0.4, 0.0], [0.0, 0.3]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env, _, t = terms_after(CFG, sc, [-1.0, 0.0], [0.0, 0.0])
    assert t["rw_im"] == pytest.approx([0.4, 0.0])
    assert t["rw_g"] == pytest.approx([0.4, 0.4])  # global: both agents get it
    assert t["rw_rc"] == pytest.approx([0.0, 0.0])  # 0.2 still open
    assert t["rw_id"][0] == pytest.approx(0.02)  # arrived inside its consumer
    assert t["rw_s"] == pytest.approx([0.02, 0.02])
    assert env.supply[0, 0, 0].item() == pytest.approx(0.0)
    assert env.remaining[0, 0, 0].item() == pytest.approx(0.2)


def test_completion_bonus_and_release_capped_by_demand():
    sc = scene(
        [[0.19, 0.0], [0.9, 0.9]], [[0.7, 0.0], [0.0, 0.3]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env, _, t = terms_after(CFG, sc, [-1.0, 0.0], [0.0, 0.0])
    assert t["rw_im"] == pytest.approx([0.6, 0.0])
    assert t["rw_rc"] == pytest.approx([0.5, 0.0])  # only the contributor
    assert env.supply[0, 0, 0].item() == pytest.approx(0.1)


def test_no_coverage_bonus_when_a_consumer_is_uncovered():
    cfg = EnvConfig(n_agents=2, n_consumers=2, n_kinds=2, modes=(0, 1), kinds_per_consumer=1)
    sc = scene(
        [[0.05, 0.0], [0.9, 0.9]],
        [[0.0, 0.3], [0.4, 0.0]],
        [[0.0, 0.0], [-0.5, -0.5]],
        [[0.0, 0.5], [0.6, 0.0]],
        [0.15, 0.15],
    )
    _, _, t = terms_after(cfg, sc, [0.0, 0.0], [0.0, 0.0])
    assert t["rw_s"] == pytest.approx([0.0, 0.0])
    assert t["rw_is"] == pytest.approx([0.02, 0.0])


def test_collision_penalty():
    sc = scene(
        [[0.5, 0.5], [0.56, 0.5]], [[0.4, 0.0], [0.0, 0.3]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env, _, t = terms_after(CFG, sc, [0.0, 0.0], [0.0, 0.0])
    expected = -5.0 * (0.1**2 - 0.06**2)
    assert t["rw_ij"] == pytest.approx([expected, expected])
    assert env.collisions.item() == 1


@pytest.mark.parametrize("delivery", ["dense", "sparse"])
@pytest.mark.parametrize("gap", [0.06, 0.12])
def test_collision_margin_penalizes_past_eps_and_counts_at_eps(delivery, gap):
    """``collision_margin = 0.5``: rw_ij reaches 0.15 (= eps 1.5) with the same quadratic form,
    the collision count stays at eps = 0.1; the per-agent ('sparse') step agrees."""
    cfg = replace(CFG, reward=RewardConfig(collision_margin=0.5))
    sc = scene(
        [[0.5, 0.5], [0.5 + gap, 0.5]], [[0.4, 0.0], [0.0, 0.3]], [[0.0, 0.0]], [[0.6, 0.5]],
        [0.15],
    )  # fmt: skip
    env = make_env(cfg, sc)
    env.delivery = delivery
    _, _, _, _, info = env.step(act([0.0, 0.0], [0.0, 0.0]))
    expected = -5.0 * (0.15**2 - gap**2)
    assert info["terms"]["rw_ij"][0].tolist() == pytest.approx([expected, expected])
    assert env.collisions.item() == (1 if gap < 0.1 else 0)


def test_boundary_penalty_and_projection():
    sc = scene(
        [[0.99, 0.0], [0.0, 0.99]], [[0.4, 0.0], [0.0, 0.3]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env, _, t = terms_after(CFG, sc, [1.0, 0.0], [0.0, 1.0])
    assert t["rw_b"] == pytest.approx([-0.04, -0.04])
    assert env.pos[0].flatten().tolist() == pytest.approx([1.0, 0.0, 0.0, 1.0])


def test_leaving_persistent_consumer_costs_global_reward():
    sc = scene(
        [[0.9, 0.9], [0.12, 0.0]], [[0.4, 0.0], [0.0, 0.3]], [[0.0, 0.0]], [[0.6, 0.5]], [0.15]
    )
    env = make_env(CFG, sc)
    assert env.outstanding[0, 0, 1].item() == pytest.approx(0.2)
    _, _, _, _, info = env.step(act([0.0, 0.0], [1.0, 0.0]))  # x = 0.17: outside
    assert info["terms"]["rw_g"][0].tolist() == pytest.approx([-0.3, -0.3])
    assert info["terms"]["rw_is"][0].tolist() == pytest.approx([0.0, 0.0])
    assert env.outstanding[0, 0, 1].item() == pytest.approx(0.5)  # persistent demand is back
    _, _, _, _, info = env.step(act([0.0, 0.0], [-1.0, 0.0]))  # back inside
    assert info["terms"]["rw_g"][0].tolist() == pytest.approx([0.3, 0.3])
