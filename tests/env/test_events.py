"""Mid-episode events (``lgtc.env.events``): after each kind the env's state is consistent
(supplies and demands conserved or changed exactly as the event says, the rows of the agent
taken or joined, the assignment recomputed on the new state)."""

from __future__ import annotations

import pytest
import torch

from lgtc.assign import solve_assignment
from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.env import SATISFIED_TOL, EnvConfig, ResourceEnv
from lgtc.env.delivery import at_consumer
from lgtc.env.events import EVENT_KINDS
from lgtc.env.scenario import sample_scene

B = 16


def _cfg(kind: str, **kw) -> EnvConfig:
    return EnvConfig(
        n_agents=6, n_consumers=3, max_steps=40, event_kinds=(kind,), event_window=(0.25, 0.5),
        **kw,
    )  # fmt: skip


def _step_all_at_event(kind: str, **kw) -> tuple[ResourceEnv, dict, dict]:
    """Every environment's event at the same step (the drawn steps are overwritten)."""
    env = ResourceEnv(_cfg(kind, **kw), batch_size=B, seed=7)
    env.event_step[:] = 15
    pol = NearestDemandHeuristic(env.cfg)
    obs = env.observe()
    for _ in range(15):
        obs, *_ = env.step(pol(env, obs))
    before = {k: v.clone() for k, v in env.state_dict().items() if k != "generator"}
    _, _, _, _, info = env.step(torch.zeros(B, 6, 2))  # no motion: only the event acts
    return env, before, info


def _assert_assignment_is_optimal_for_the_new_state(env: ResourceEnv) -> None:
    req = env.requirement().clamp_min(env.cfg.assign_demand_floor)
    res = solve_assignment(env.supply, req, env._dist(), env.active)
    assert torch.equal(env.assignment, res.assignment)


def test_every_episode_has_one_event_in_the_window_and_none_by_default():
    env = ResourceEnv(_cfg("loss"), batch_size=200, seed=1)
    assert (env.event_kind == EVENT_KINDS.index("loss")).all()
    assert env.event_step.min() >= 10 and env.event_step.max() < 20
    assert len(set(env.event_step.tolist())) > 5
    env = ResourceEnv(_cfg("loss", event_prob=0.5), batch_size=400, seed=1)
    assert 150 < int((env.event_kind >= 0).sum()) < 250
    # The default task draws nothing beyond its scene: the generator is where the scene left it.
    cfg = EnvConfig()
    env = ResourceEnv(cfg, batch_size=4, seed=3)
    gen = torch.Generator().manual_seed(3)
    sample_scene(cfg, 4, gen)
    assert torch.equal(env.gen.get_state(), gen.get_state())
    assert (env.event_step == -1).all() and (env.event_kind == -1).all()


@pytest.mark.parametrize("kind", ["drain", "loss", "loss2"])
def test_an_agent_taken_out_leaves_the_game_and_the_assignment_is_recomputed(kind):
    env, before, info = _step_all_at_event(kind)
    count = 2 if kind == "loss2" else 1
    who = env.event_agents[:, :count]
    assert (who >= 0).all() and env.event_done.all()
    if count == 2:
        assert (who[:, 0] != who[:, 1]).all()
    b = torch.arange(B).unsqueeze(-1).expand(-1, count)
    assert before["active"][b, who].all() and not env.active[b, who].any()
    # Everyone else keeps its state; the taken agents stay where they were.
    assert int(env.active.sum()) == int(before["active"].sum()) - count * B
    assert torch.equal(env.pos, before["pos"])
    pers = env._pers > 0
    inst_released = info["released"].sum()
    if kind == "drain":  # the persistent supplies drop to 0; the instantaneous ones are kept
        assert (before["supply"][b, who][..., pers] > 0).any(-1).all()
        assert (env.supply[b, who][..., pers] == 0).all()
        assert torch.equal(env.supply[b, who][..., ~pers], before["supply"][b, who][..., ~pers])
    else:  # a lost agent keeps its supply (it is out of the game, not emptied)
        assert torch.equal(env.supply[b, who], before["supply"][b, who])
    # Conservation over the step: what left the supplies reached the consumers.
    drop = (before["supply"] - env.supply)[..., ~pers].sum()
    assert torch.allclose(drop, inst_released)
    assert torch.allclose((before["remaining"] - env.remaining)[..., ~pers].sum(), inst_released)
    # The taken agents are out of the graph, at no consumer, assigned to none, unrewarded.
    S = env.observe().S
    assert (S[b, who].abs().sum(-1) == 0).all() and (S[b, :, who].abs().sum(-1) == 0).all()
    assert (env.assignment[b, who] == -1).all()
    assert (info["terms"]["rw_g"][b, who] == 0).all()
    _assert_assignment_is_optimal_for_the_new_state(env)
    # The outstanding demand is the new state's (no agent taken still counts).
    at = at_consumer(env._dist(), env.radius, env.active)
    assert torch.allclose(env.outstanding, env._outstanding(at, env.supply)[0])


def test_covering_takes_an_agent_alone_at_a_consumer_when_there_is_one():
    env = ResourceEnv(_cfg("loss"), batch_size=B, seed=7)
    env.event_step[:] = 15
    pol = NearestDemandHeuristic(env.cfg)
    obs = env.observe()
    for _ in range(15):
        obs, *_ = env.step(pol(env, obs))
    at = at_consumer(env._dist(), env.radius, env.active)
    needs = (env.requirement() > SATISFIED_TOL).any(-1)  # [B, M]
    alone = (at & ((at.sum(1) == 1) & needs).unsqueeze(1)).any(-1)  # [B, N]
    assert alone.any(-1).sum() >= B // 2  # the check below has cases
    env.step(torch.zeros(B, 6, 2))
    who = env.event_agents[:, 0]
    has = alone.any(-1)
    assert alone[has, who[has]].all()
    # 'random' ignores coverage: the agent of the highest score.
    env = ResourceEnv(_cfg("loss", event_target="random"), batch_size=B, seed=7)
    env.event_step[:] = 1
    score = env.event_score.clone()
    env.step(torch.zeros(B, 6, 2))
    assert (env.event_agents == -1).all()  # due at step 1, the second one
    env.step(torch.zeros(B, 6, 2))
    assert torch.equal(env.event_agents[:, 0], score.argmax(-1))


def test_a_joining_agent_waits_at_the_edge_then_plays_with_its_supply():
    env = ResourceEnv(_cfg("join"), batch_size=B, seed=5)
    slot = env.event_agents[:, 0]
    b = torch.arange(B)
    assert (slot >= 0).all() and not env.active[b, slot].any()
    assert env.active.sum() == B * 5
    p = env.pos[b, slot]
    assert torch.allclose(p.abs().amax(-1), torch.ones(B, dtype=p.dtype))  # on the edge
    assert (env.assignment[b, slot] == -1).all()
    supply0 = env.supply[b, slot].clone()
    assert (supply0.sum(-1) > 0).all()  # it was dealt a supply
    event = env.event_step.clone()
    pol = NearestDemandHeuristic(env.cfg)
    obs = env.observe()
    joined_at = torch.full((B,), -1)
    while int(env.steps[0]) < env.cfg.max_steps:
        k = int(env.steps[0])
        obs, reward, _, _, _ = env.step(pol(env, obs))
        now = env.active[b, slot]
        assert torch.equal(now, k >= event)  # inactive before its step, active from it
        waiting = k < event
        assert torch.equal(env.pos[b, slot][waiting], p[waiting])  # it waits, unrewarded
        assert (reward[b, slot][waiting] == 0).all()
        assert (obs.S[b, slot].abs().sum(-1)[waiting] == 0).all()
        joined_at[(k == event)] = k
        if (k == event).any():
            j = k == event
            assert (env.assignment[b, slot][j] >= 0).all()  # it has a consumer at once
    assert torch.equal(joined_at, event)
    assert env.event_done.all()
    moved = (env.pos[b, slot] - p).norm(dim=-1) > 0
    assert moved.any()  # active agents move (the heuristic sends them somewhere)
    # It brought its own supply: released instantaneous supply only after joining.
    assert (env.supply[b, slot] <= supply0).all()


def test_a_new_consumer_appears_with_its_dealt_demand():
    cfg = _cfg("demand")
    env = ResourceEnv(cfg, batch_size=B, seed=9)
    ref = sample_scene(cfg, B, torch.Generator().manual_seed(9))
    b, m = torch.arange(B), env.event_consumer
    assert (m >= 0).all()
    held = ref.demand[b, m].to(env.dtype)
    assert torch.equal(env.event_demand, held) and (held.sum(-1) > 0).all()
    assert (env.demand0[b, m] == 0).all() and (env.remaining[b, m] == 0).all()
    assert (env.outstanding[b, m] == 0).all()
    other = torch.ones(B, cfg.n_consumers, dtype=torch.bool)
    other[b, m] = False
    assert torch.equal(env.demand0[other], ref.demand.to(env.dtype)[other])
    # Eq. QP is solved without the consumer yet to appear: nobody is parked there.
    keep = torch.ones(B, cfg.n_consumers, dtype=torch.bool)
    keep[b, m] = False
    req = env.requirement().clamp_min(cfg.assign_demand_floor)[keep].view(B, -1, cfg.n_kinds)
    dist = env._dist().transpose(1, 2)[keep].view(B, -1, cfg.n_agents).transpose(1, 2)
    res = solve_assignment(env.supply, req, dist, env.active)
    cols = keep.nonzero()[:, 1].view(B, -1)
    assert torch.equal(env.assignment, cols.gather(1, res.assignment))
    env.event_step[:] = 15
    pol = NearestDemandHeuristic(env.cfg)
    obs = env.observe()
    for _ in range(15):
        obs, *_ = env.step(pol(env, obs))
        assert not (env.assignment == m.unsqueeze(-1)).any()
    before = {k: v.clone() for k, v in env.state_dict().items() if k != "generator"}
    _, _, _, _, info = env.step(torch.zeros(B, 6, 2))
    assert torch.equal(env.demand0, ref.demand.to(env.dtype))  # every consumer as dealt
    assert torch.equal(env.remaining[b, m], held - info["released_at"][b, m])
    # Other consumers' remaining demand moved only by what was released there.
    assert torch.allclose((before["remaining"] - env.remaining)[other], info["released_at"][other])
    # The paper's assumption holds again with every consumer: supply <= demand per kind.
    assert (env.supply0.sum(1) <= env.demand0.sum(1) + 1e-6).all()
    needs = (env.requirement()[b, m] > 0).any(-1)
    assert needs.all()
    _assert_assignment_is_optimal_for_the_new_state(env)
    assert ((env.assignment == m.unsqueeze(-1)).any(-1)).all()  # someone is sent there


def test_the_events_resume_bit_for_bit():
    cfg = EnvConfig(
        n_agents=6, n_consumers=3, max_steps=30, event_kinds=EVENT_KINDS, event_window=(0.1, 0.9)
    )
    env = ResourceEnv(cfg, batch_size=8, seed=2)
    pol = NearestDemandHeuristic(cfg)

    def run(e: ResourceEnv, steps: int) -> list[torch.Tensor]:
        out, obs = [], e.observe()
        for _ in range(steps):
            obs, r, _, trunc, _ = e.step(pol(e, obs))
            out += [e.pos.clone(), e.active.clone(), r.clone(), e.demand0.clone()]
            if trunc.any():
                obs = e.reset_where(trunc)
        return out

    run(env, 12)
    saved = env.state_dict()
    a = run(env, 40)
    other = ResourceEnv(cfg, batch_size=8, seed=99)
    other.load_state_dict(saved)
    b = run(other, 40)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert len(set(env.event_kind.tolist())) > 1


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"event_kinds": ("lost",)}, "event_kinds"),
        ({"event_kinds": "loss"}, "event_kinds"),
        ({"event_kinds": ("loss",), "event_prob": 1.5}, "event_prob"),
        ({"event_kinds": ("loss",), "event_window": (0.0, 0.5)}, "event_window"),
        ({"event_kinds": ("loss",), "event_window": (0.6, 0.5)}, "event_window"),
        ({"event_kinds": ("loss",), "event_target": "nearest"}, "event_target"),
        ({"event_kinds": ("drain",), "modes": (0, 0, 0, 0)}, "event_kinds"),
        ({"event_kinds": ("demand",), "n_consumers": 1}, "n_consumers"),
        ({"event_kinds": ("loss2",), "n_agents": 2, "n_consumers": 1, "n_kinds": 2,
          "kinds_per_consumer": 1}, "n_agents"),
    ],
)  # fmt: skip
def test_bad_event_settings_are_refused(kw, field):
    with pytest.raises(ValueError, match=field):
        EnvConfig(**kw)
