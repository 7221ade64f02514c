"""The centralized expert: it completes easy tasks, never collides, packs crowded consumers,
and beats the greedy heuristic."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ctl_helpers import F64, circle, make_env, matched_scene, rollout, separated

from lgtc.control import Expert, ExpertConfig, NearestDemandHeuristic
from lgtc.control.slots import capacity, slot_offsets
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.scenario import Scene
from lgtc.eval.rollout import Step, run_episodes, run_steps

CORNERS = [[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]


def easy_cfg(mode: int, n: int = 4, **kw) -> EnvConfig:
    return EnvConfig(
        n_agents=n, n_consumers=n, n_kinds=n, kinds_per_consumer=1, modes=(mode,) * n, **kw
    )


def test_easy_instantaneous_scene_is_fully_satisfied():
    cfg = easy_cfg(0, max_steps=80)
    agents = circle(4, 0.3, phase=0.4)
    env = make_env(cfg, matched_scene(cfg, agents, CORNERS))
    out = rollout(env, Expert(cfg))
    assert float(out["info"]["demand_satisfied"][0]) == pytest.approx(1.0, abs=1e-9)
    assert float(env.remaining.sum()) == pytest.approx(0.0, abs=1e-9)
    assert out["vmax"] <= cfg.v_max * (1 + 1e-6)


def test_easy_persistent_scene_covers_every_consumer():
    cfg = easy_cfg(1, max_steps=80)
    agents = circle(4, 0.3, phase=0.4)
    env = make_env(cfg, matched_scene(cfg, agents, CORNERS))
    rollout(env, Expert(cfg))
    assert float(env.outstanding.max()) <= 1e-9  # every consumer covered at the end
    d = (env.pos[0] - env.consumer_pos[0]).norm(dim=-1)
    assert (d <= cfg.consumer_radius).all()


def test_antipodal_crossing_is_collision_free_and_completes():
    # 8 agents on a circle, each sent to the consumer on the opposite side: all paths cross.
    cfg = easy_cfg(1, n=8, max_steps=120)
    start = circle(8, 0.8)
    env = make_env(cfg, matched_scene(cfg, start, -start))
    out = rollout(env, Expert(cfg))
    assert out["dmin"] >= cfg.collision_eps
    assert int(env.collisions.sum()) == 0
    assert float(env.outstanding.max()) <= 1e-9  # no deadlock: every consumer reached


@pytest.mark.parametrize("n", [7, 10])
def test_crowded_consumer_packs_agents_inside(n):
    # One consumer, n agents all needed there (capacity of R = 0.15 is 8 slots).
    cfg = EnvConfig(
        n_agents=n, n_consumers=1, n_kinds=1, modes=(1,), kinds_per_consumer=1, max_steps=100
    )
    gen = torch.Generator().manual_seed(1)
    sc = Scene(
        separated(gen, 1, n, 0.15),
        torch.full((1, n, 1), 0.3, dtype=F64),
        torch.zeros(1, 1, 2, dtype=F64),
        torch.full((1, 1, 1), 0.3 * n, dtype=F64),
        torch.full((1, 1), 0.15, dtype=F64),
    )
    env = make_env(cfg, sc)
    expert = Expert(cfg)
    out = rollout(env, expert)
    assert out["dmin"] >= cfg.collision_eps and int(env.collisions.sum()) == 0
    inside = int(((env.pos[0] - env.consumer_pos[0, 0]).norm(dim=-1) <= 0.15).sum())
    assert inside == min(n, capacity(0.15, expert.cfg.slot_spacing, expert.cfg.slot_margin))


def test_dense_random_scenes_are_collision_free():
    cfg = EnvConfig(n_agents=20, n_consumers=4, max_steps=150)
    gen = torch.Generator().manual_seed(2)
    ref = ResourceEnv(cfg, batch_size=4, dtype=F64, seed=11)
    starts = separated(gen, 4, 20, 0.11)  # start outside every safety disk
    env = make_env(cfg, Scene(starts, ref.supply, ref.consumer_pos, ref.demand0, ref.radius))
    out = rollout(env, Expert(cfg))
    assert out["dmin"] >= cfg.collision_eps
    assert int(env.collisions.sum()) == 0
    assert out["vmax"] <= cfg.v_max * (1 + 1e-6)


def test_random_dense_resets_never_collide():
    # Resets place agents at least eps apart; with avoidance no pair ever comes within eps.
    cfg = EnvConfig(n_agents=20, n_consumers=4, max_steps=100)
    env = ResourceEnv(cfg, batch_size=6, dtype=F64, seed=3)
    eye = torch.eye(20, dtype=torch.bool)
    d0 = (env.pos.unsqueeze(2) - env.pos.unsqueeze(1)).norm(dim=-1).masked_fill(eye, 9.0)
    assert (d0 >= cfg.collision_eps).all()
    assert (d0 < 3 * cfg.collision_eps).any()  # dense: the check is not vacuous
    dists: list[torch.Tensor] = []

    def on_step(s: Step) -> None:
        p = s.env.pos
        dists.append((p.unsqueeze(2) - p.unsqueeze(1)).norm(dim=-1).masked_fill(eye, 9.0))

    run_steps(env, Expert(cfg), cfg.max_steps, on_step)
    d = torch.stack(dists)
    assert len(dists) == cfg.max_steps and (d >= cfg.collision_eps).all()
    assert d.min().item() < 2 * cfg.collision_eps  # agents did get close


def test_beats_the_heuristic_on_the_default_task():
    cfg = EnvConfig()
    expert = run_episodes(cfg, Expert(cfg), 20, 0, 20)
    heur = run_episodes(cfg, NearestDemandHeuristic(cfg), 20, 0, 20)
    assert expert["demand_satisfied"] > heur["demand_satisfied"]
    assert expert["return_per_agent"] > heur["return_per_agent"]
    assert expert["collisions"] < 0.05 * heur["collisions"]


def test_disabled_agents_get_zero_action():
    cfg = EnvConfig(
        n_agents=5,
        n_consumers=3,
        n_kinds=1,
        modes=(1,),
        kinds_per_consumer=1,
        discharging=True,
        drain_events=((3, 1),),
        max_steps=20,
    )
    env = ResourceEnv(cfg, batch_size=2, dtype=F64, seed=0)
    expert = Expert(cfg)
    for t in range(10):
        u = expert.act(env)
        if t > 3:
            assert not env.active[:, 1].any()
            assert (u[:, 1] == 0).all()
        env.step(u)


def test_slot_layouts_fit_and_keep_the_spacing():
    for k in range(1, capacity(0.15, 0.12, 0.01) + 1):
        off = slot_offsets(k, 0.15, 0.12, 0.01)
        assert (np.linalg.norm(off, axis=-1) <= 0.14 + 1e-12).all()
        d = np.linalg.norm(off[:, None] - off[None], axis=-1) + 9 * np.eye(k)
        assert d.min() >= 0.12 - 1e-12
    assert capacity(0.15, 0.12, 0.01) == 8


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"safe_distance": 0.05}, "safe_distance"),
        ({"gain": 40.0}, "gain"),
        ({"gamma": 25.0}, "gamma"),
        ({"slot_spacing": 0.1}, "slot_spacing"),
        ({"solver": "gurobi"}, "solver"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Expert(EnvConfig(), cfg=ExpertConfig(**kwargs))
