"""The event curriculum (``TrainConfig.late_event_kinds``): the episodes that start after the
switch draw the late kinds, the ones under way keep theirs, a run resumes across the switch
bit for bit, and bad settings are refused naming the field."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.runner import iterate, train
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.events import EVENT_KINDS

JOIN, LOSS = EVENT_KINDS.index("join"), EVENT_KINDS.index("loss")


def _cfg(tiny_config, path, total=4 * 64, at=2 * 64):
    c = tiny_config(path, total=total)
    env = replace(c.env, event_kinds=("join",), event_prob=1.0)
    return replace(c, env=env, late_event_kinds=("loss",), late_events_at=at)


def test_episodes_started_after_the_switch_draw_the_late_kinds(tiny_config, tmp_path):
    tr = PPOTrainer(_cfg(tiny_config, tmp_path))
    T = tr.cfg.run.steps_per_env  # 16 steps per environment and iteration, episodes of 12
    assert tr.cfg.env.max_steps < T
    kinds = []
    for _ in range(4):
        iterate(tr)
        kinds.append(tr.env.event_kind.clone())
    # every episode under way began in the iteration just collected
    assert (kinds[0] == JOIN).all() and (kinds[1] == JOIN).all()
    assert (kinds[2] == LOSS).all() and (kinds[3] == LOSS).all()
    assert tr.env.cfg.event_kinds == ("loss",)
    assert tr.cfg.event_kinds_at(0) == ("join",) and tr.cfg.event_kinds_at(128) == ("loss",)


def test_the_episodes_under_way_keep_their_event():
    env = ResourceEnv(
        EnvConfig(event_kinds=("join",), event_window=(0.5, 0.6)), batch_size=6, seed=1
    )
    before = env.event_kind.clone()
    env.set_event_kinds(("loss",))
    assert torch.equal(env.event_kind, before) and (before == JOIN).all()
    env.reset()
    assert (env.event_kind == LOSS).all()
    with pytest.raises(ValueError, match="event kinds"):
        env.set_event_kinds(())
    plain = ResourceEnv(EnvConfig(), batch_size=2, seed=1)
    plain.set_event_kinds(())  # unchanged: nothing to do
    with pytest.raises(ValueError, match="on a task with events"):
        plain.set_event_kinds(("loss",))


def test_a_run_resumes_across_the_switch_bit_for_bit(tiny_config, tmp_path):
    full = train(_cfg(tiny_config, tmp_path / "full"))
    part = tmp_path / "part"
    train(_cfg(tiny_config, part, total=64))
    resumed = train(resume=part, extend_to=4 * 64)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters(), strict=True):
        assert torch.equal(a, b)
    for k in ("pos", "active", "event_kind", "event_step", "event_agents"):
        assert torch.equal(getattr(full.env, k), getattr(resumed.env, k))


def test_bad_curriculum_settings_are_refused(tiny_config, tmp_path):
    c = _cfg(tiny_config, tmp_path)
    with pytest.raises(ValueError, match="late_event_kinds"):
        replace(c, env=replace(c.env, event_kinds=()))  # the task has no events
    with pytest.raises(ValueError, match="late_event_kinds"):
        replace(c, late_event_kinds=("lost",))
    with pytest.raises(ValueError, match="late_event_kinds"):
        replace(c, late_event_kinds=("loss2",), mixed_sizes=((2, 2),))  # 2 agents, loss2 needs 3
    with pytest.raises(ValueError, match="late_events_at"):
        replace(c, late_events_at=-1)
    with pytest.raises(ValueError, match="late_event_kinds"):
        replace(c, algo="vdn-sac")
