"""Determinism, bad input, discharging and the VMAS-like API."""

from __future__ import annotations

import math

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv


def rollout(env: ResourceEnv, steps: int, seed: int) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        u = torch.rand(env.pos.shape, generator=gen) * 1.4 - 0.7
        _, r, _, _, _ = env.step(u)
        out += [env.pos.clone(), r]
    return out


def test_same_seed_same_episode_and_different_seeds_differ():
    a = ResourceEnv(EnvConfig(), batch_size=3, seed=7)
    b = ResourceEnv(EnvConfig(), batch_size=3, seed=7)
    c = ResourceEnv(EnvConfig(), batch_size=3, seed=8)
    ra, rb, rc = rollout(a, 20, 1), rollout(b, 20, 1), rollout(c, 20, 1)
    assert all(torch.equal(x, y) for x, y in zip(ra, rb))
    assert not torch.equal(a.demand0, c.demand0)
    assert not all(torch.equal(x, y) for x, y in zip(ra, rc))


def test_single_env_index_reset_is_seeded_and_leaves_others():
    env = ResourceEnv(EnvConfig(), batch_size=4, seed=0)
    others = env.pos[[0, 2, 3]].clone()
    env.reset(seed=11, env_index=1)
    first = (env.pos[1].clone(), env.supply[1].clone(), env.demand0[1].clone())
    assert torch.equal(env.pos[[0, 2, 3]], others)
    env.reset(seed=11, env_index=1)
    assert torch.equal(env.pos[1], first[0]) and torch.equal(env.supply[1], first[1])
    assert torch.equal(env.demand0[1], first[2])
    with pytest.raises(ValueError, match="env_index"):
        env.reset(env_index=4)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_agents": 2, "n_consumers": 3}, "n_agents"),
        ({"dim": 4}, "dim"),
        ({"dt": -0.1}, "dt"),
        ({"v_max": math.nan}, "v_max"),
        ({"collision_eps": 0.2}, "collision_eps"),
        ({"modes": (0, 1)}, "modes"),
        ({"kinds_per_consumer": 5}, "kinds_per_consumer"),
        ({"demand_range": (1.0, 0.5)}, "demand_range"),
        ({"assign_solver": "gurobi"}, "assign_solver"),
        ({"drain_events": ((10, 0),)}, "drain_events"),
        ({"max_steps": 0}, "max_steps"),
    ],
)
def test_invalid_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        EnvConfig(**kwargs)


def test_bad_actions_raise_clear_errors():
    env = ResourceEnv(EnvConfig(), batch_size=2, seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(2, 10, 3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(torch.full((2, 10, 2), math.nan))
    with pytest.raises(ValueError, match="infinite"):
        env.step(torch.full((2, 10, 2), math.inf))
    with pytest.raises(ValueError, match="v_max"):
        env.step(torch.full((2, 10, 2), 2.0))
    with pytest.raises(TypeError, match="unknown"):
        ResourceEnv(EnvConfig(), batch_size=1, colour="red")
    lax = ResourceEnv(EnvConfig(strict_actions=False), batch_size=1, seed=0, dtype=torch.float64)
    p0 = lax.pos.clone()
    lax.step(torch.full((1, 10, 2), 5.0))
    moved = (lax.pos - p0).norm(dim=-1)
    assert (moved <= 0.05 + 1e-12).all()  # clipped radially to v_max * dt (or the boundary)


def test_truncation_not_termination_and_step_past_end_raises():
    env = ResourceEnv(EnvConfig(max_steps=3), batch_size=2, seed=0)
    for t in range(3):
        _, _, term, trunc, _ = env.step(torch.zeros(2, 10, 2))
        assert not term.any()
        assert bool(trunc.all()) == (t == 2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(torch.zeros(2, 10, 2))
    env.reset()
    env.step(torch.zeros(2, 10, 2))


def test_scripted_drain_disables_agent():
    cfg = EnvConfig(
        n_agents=5,
        n_consumers=3,
        n_kinds=1,
        modes=(1,),
        kinds_per_consumer=1,
        discharging=True,
        drain_events=((4, 2),),
        max_steps=10,
    )
    env = ResourceEnv(cfg, batch_size=2, seed=0, dtype=torch.float64)
    for t in range(10):
        p = env.pos.clone()
        _, r, _, _, info = env.step(torch.full((2, 5, 2), 0.5))
        assert bool(env.active[:, 2].any()) == (t < 4)
        if t >= 4:
            assert torch.equal(env.pos[:, 2], p[:, 2])  # it stopped
            assert (r[:, 2] == 0).all()
            assert (info["delivered_persistent"][:, 2] == 0).all()
            assert (info["assignment"][:, 2] == -1).all() or t == 4
    assert (env.supply[:, 2] == 0).all()


def test_assignment_sends_agents_to_consumers_that_want_their_kind():
    # Agent 0 carries kind 0 and sits next to consumer 1 (which wants kind 1); agent 1 the
    # reverse. The literal Eq. QP (floor 0) finds the swapped, useless assignment cheaper;
    # the demand floor makes Eq. QP match kinds.
    from lgtc.env.scenario import Scene

    def t(x):
        return torch.tensor([x], dtype=torch.float64)

    sc = Scene(
        t([[0.5, 0.5], [-0.5, -0.5]]), t([[0.5, 0.0], [0.0, 0.5]]),
        t([[-0.5, -0.4], [0.5, 0.4]]), t([[0.5, 0.0], [0.0, 0.5]]), t([0.15, 0.15]),
    )  # fmt: skip
    kw = {"n_agents": 2, "n_consumers": 2, "n_kinds": 2, "kinds_per_consumer": 1, "modes": (0, 0)}
    literal = ResourceEnv(EnvConfig(assign_demand_floor=0.0, **kw), dtype=torch.float64)
    literal.set_scene(sc)
    assert literal.assignment[0].tolist() == [1, 0]
    floored = ResourceEnv(EnvConfig(**kw), dtype=torch.float64)
    floored.set_scene(sc)
    assert floored.assignment[0].tolist() == [0, 1]


def test_non_strict_huge_actions_move_at_v_max():
    """docs/semantics.md §1: a command faster than v_max is scaled radially onto the ball, even
    one whose squared norm overflows float32 (1e20)."""
    from lgtc.env.core import radial_clip

    cfg = EnvConfig(
        n_agents=3, n_consumers=2, n_kinds=2, kinds_per_consumer=1, strict_actions=False
    )
    env = ResourceEnv(cfg, batch_size=1, seed=0)
    env.reset(seed=0)
    env.pos[0] = torch.tensor([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0]])
    u = torch.tensor([[[1e20, 0.0], [0.0, -3e38], [0.3, 0.4]]])
    env.step(u)
    step = cfg.dt * cfg.v_max
    torch.testing.assert_close(env.pos[0, 0], torch.tensor([step, 0.0]))
    torch.testing.assert_close(env.pos[0, 1], torch.tensor([0.5, -step]))
    torch.testing.assert_close(env.pos[0, 2], torch.tensor([-0.5 + 0.3 * cfg.dt, 0.4 * cfg.dt]))
    big = radial_clip(torch.tensor([[1e20, 1e20], [0.0, 0.0]]), 2.0)
    torch.testing.assert_close(big, torch.tensor([[2**0.5, 2**0.5], [0.0, 0.0]]))
