"""Teacher-student training (``TrainConfig.teacher='expert'``): the labels are the expert's
(Eq. QP) choice of consumer for the visited states, the student never sees them, the
imitation weight decays to zero, and a guided run resumes bit for bit."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.algos import PPOConfig, TrainConfig
from lgtc.algos.losses import action_imitation, attention_imitation
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.runner import train


def _guided(tiny_config, path, total=3 * 64, **ppo):
    cfg = tiny_config(path, total=total, teacher="expert")
    return replace(cfg, ppo=replace(cfg.ppo, **ppo)) if ppo else cfg


def test_attention_imitation_by_hand():
    xi = torch.tensor([[[0.7, 0.2, 0.1], [0.1, 0.1, 0.8], [0.3, 0.3, 0.4]]])  # [1, N=3, M=3]
    target = torch.tensor([[0, 0, -1]])  # agent 2 has no target
    loss, d = attention_imitation(xi, target)
    assert loss.item() == pytest.approx(-(torch.tensor(0.7).log() + torch.tensor(0.1).log()) / 2)
    assert d["agreement"].item() == pytest.approx(0.5)
    mask = torch.tensor([[True, False, True]])  # agent 1 disabled
    loss, d = attention_imitation(xi, target, mask)
    assert loss.item() == pytest.approx(-torch.tensor(0.7).log().item())
    assert d["agreement"].item() == 1.0


def test_labels_are_the_assignment_of_the_visited_states(tiny_config, tmp_path):
    tr = PPOTrainer(_guided(tiny_config, tmp_path))
    first = tr.env.assignment.clone()
    ro = tr.collect()
    T, B, N = ro.logp.shape
    assert ro.teacher is not None and ro.teacher.shape == (T, B, N)
    assert torch.equal(ro.teacher[0], first)  # the state the student acted in at t = 0
    assert torch.equal(ro.teacher[-1] >= 0, ro.valid[-1])  # active agents have a consumer
    assert PPOTrainer(tiny_config(tmp_path / "rl")).collect().teacher is None


def test_the_student_does_not_see_the_assignment(tiny_config, tmp_path):
    tr = PPOTrainer(_guided(tiny_config, tmp_path))
    env, net = tr.env, tr.policy
    out, x, aux = net(env.observe(), tr.team.x_pi)
    env.assignment = torch.flip(env.assignment, dims=[-1]).roll(1, dims=0)  # another "answer"
    obs = env.observe()
    out2, x2, aux2 = net(obs, tr.team.x_pi)
    assert torch.equal(out.mean, out2.mean) and torch.equal(x, x2) and torch.equal(aux.xi, aux2.xi)
    assert "assignment" not in obs.__dataclass_fields__


def test_imitation_weight_decays_to_zero(tiny_config, tmp_path):
    cfg = _guided(tiny_config, tmp_path, imitation_coef=2.0, imitation_steps=128)
    tr = PPOTrainer(cfg)
    assert tr.imitation_coef() == 2.0
    tr.iteration = 1  # 64 of 128 steps done
    assert tr.imitation_coef() == pytest.approx(1.0)
    tr.iteration = 2
    assert tr.imitation_coef() == 0.0
    assert tr.collect().teacher is None  # past the decay nothing is labelled
    logs = tr.update(tr.collect())
    assert logs["imitation_coef"] == 0.0 and logs["imitation_loss"] == 0.0
    assert PPOTrainer(tiny_config(tmp_path / "rl")).imitation_coef() == 0.0


def test_imitation_moves_the_attention_towards_the_teacher(tiny_config, tmp_path):
    """After a few guided iterations the attention's cross-entropy on the teacher's labels of
    fresh states is lower than that of the same network at initialization."""
    cfg = _guided(tiny_config, tmp_path, total=8 * 64, imitation_coef=5.0, imitation_steps=10**6)
    trained = train(cfg)
    ro = trained.collect()
    initial = PPOTrainer(cfg).policy

    def ce(net) -> float:
        _, _, aux = net.forward_sequence(ro.obs, ro.x_pi[0], ro.first)
        return attention_imitation(aux.xi, ro.teacher, ro.valid)[0].item()

    with torch.no_grad():
        assert ce(trained.policy) < ce(initial)


def test_guided_run_resumes_bit_for_bit(tiny_config, tmp_path):
    full = train(_guided(tiny_config, tmp_path / "full", imitation_steps=128))
    part = tmp_path / "part"
    train(_guided(tiny_config, part, total=64, imitation_steps=128))
    resumed = train(resume=part, extend_to=3 * 64)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters()):
        assert torch.equal(a, b)


def test_action_imitation_weighs_moving_and_still_steps_equally():
    mean = torch.tensor([[[0.5, 0.0], [0.0, 0.0], [0.1, 0.0], [0.0, 0.2]]])  # [1, N=4, 2]
    target = torch.tensor([[[1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])  # 2 move, 2 hold
    loss, d = action_imitation(mean, target, None, scale=1.0)
    moving, still = (0.25 + 1.0) / 2, (0.01 + 0.04) / 2
    assert loss.item() == pytest.approx((moving + still) / 2)
    assert d["moving_share"].item() == pytest.approx(0.5)
    loss, _ = action_imitation(mean, target, torch.tensor([[True, False, True, True]]), scale=2.0)
    assert loss.item() == pytest.approx((0.25 + (0.01 + 0.04) / 2) / 2 / 4)
    still_only, _ = action_imitation(mean[:, 2:], target[:, 2:], None, scale=1.0)
    assert still_only.item() == pytest.approx(still)  # no moving sample: the still mean alone


def test_action_labels_are_the_experts_velocities(tiny_config, tmp_path):
    from lgtc.control.expert import Expert

    cfg = _guided(tiny_config, tmp_path, imitation_target="action")
    tr = PPOTrainer(cfg)
    expected = Expert(cfg.env).act(tr.env)
    ro = tr.collect()
    assert ro.teacher is None and ro.teacher_action is not None
    assert ro.teacher_action.shape == ro.actions.shape
    assert torch.equal(ro.teacher_action[0], expected)  # the state the student acted in at t=0
    assert (ro.teacher_action.norm(dim=-1) <= cfg.env.v_max + 1e-6).all()
    logs = tr.update(ro)
    assert logs["action_imitation_loss"] > 0 and logs["imitation_loss"] == 0.0
    both = PPOTrainer(_guided(tiny_config, tmp_path / "b", imitation_target="both")).collect()
    assert both.teacher is not None and both.teacher_action is not None


def test_guided_run_with_action_labels_resumes_bit_for_bit(tiny_config, tmp_path):
    kw = {"imitation_steps": 128, "imitation_target": "both"}
    full = train(_guided(tiny_config, tmp_path / "full", **kw))
    part = tmp_path / "part"
    train(_guided(tiny_config, part, total=64, **kw))
    resumed = train(resume=part, extend_to=3 * 64)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters()):
        assert torch.equal(a, b)


def test_teacher_is_for_the_ppo_methods_only(tiny_config, tmp_path):
    with pytest.raises(ValueError, match="teacher"):
        tiny_config(tmp_path, algo="vdn-sac", teacher="expert")
    with pytest.raises(ValueError, match="teacher"):
        TrainConfig(teacher="oracle")
    with pytest.raises(ValueError, match="imitation_target"):
        PPOConfig(imitation_target="velocity")


def test_imitation_after_the_event_gets_the_extra_weight(tiny_config, tmp_path):
    cfg = _guided(tiny_config, tmp_path, imitation_target="both", imitation_event_extra=2.0)
    cfg = replace(cfg, env=replace(cfg.env, event_kinds=("loss",), event_prob=1.0))
    tr = PPOTrainer(cfg)
    ro = tr.collect()
    after = ro.after_event  # [T, B]: False until the episode's event, then True until a reset
    assert after is not None and bool(after.any()) and bool((~after).any())
    for b in range(after.shape[1]):
        for t in range(1, after.shape[0]):
            assert not (after[t - 1, b] and not after[t, b]) or bool(ro.first[t, b])
    mb = tr._sequences(ro)
    pout, _, aux = tr.policy.forward_sequence(mb.obs, mb.x_pi[0], mb.first)
    loss, logs = tr.teacher.loss(pout, aux, mb)
    il, _ = attention_imitation(aux.xi, mb.teacher, mb.valid)
    al, _ = action_imitation(pout.mean, mb.teacher_action, mb.valid, cfg.env.v_max)
    m = mb.valid & mb.after_event.unsqueeze(-1)
    ia, _ = attention_imitation(aux.xi, mb.teacher, m)
    aa, _ = action_imitation(pout.mean, mb.teacher_action, m, cfg.env.v_max)
    torch.testing.assert_close(loss, il + al + 2.0 * (ia + aa))
    assert logs["imitation_loss"] == pytest.approx(il.item())
    # without the switch no flag is stored and the loss is the plain one
    plain = PPOTrainer(_guided(tiny_config, tmp_path / "plain", imitation_target="both"))
    assert plain.collect().after_event is None
    with pytest.raises(ValueError, match="imitation_event_extra"):
        PPOConfig(imitation_event_extra=-1.0)


def test_guided_presence_run_with_events_resumes_bit_for_bit(tiny_config, tmp_path):
    """The switches of the 'guided-presence' preset (events in every episode, the coverage and
    presence observations and features) in a tiny run: the rollouts carry the presence count,
    and a resumed run ends with the same weights as an uninterrupted one."""

    def cfg(path, total=3 * 64):
        c = _guided(tiny_config, path, total=total, imitation_target="both")
        env = replace(c.env, event_kinds=("loss", "join"), event_prob=1.0,
                      observe_coverage=True, observe_presence=True)  # fmt: skip
        model = replace(c.model, coverage_features=True, presence_features=True)
        return replace(c, env=env, model=model)

    ro = PPOTrainer(cfg(tmp_path / "ro")).collect()
    assert ro.obs.consumer_present is not None and bool((ro.obs.consumer_present >= 0).all())
    full = train(cfg(tmp_path / "full"))
    part = tmp_path / "part"
    train(cfg(part, total=64))
    resumed = train(resume=part, extend_to=3 * 64)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters(), strict=True):
        assert torch.equal(a, b)
