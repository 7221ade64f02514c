"""SAC: the squashed Gaussian, hand-checked losses, polyak targets, the critic, short runs,
exact resume."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from torch import nn

from lgtc.algos import SACConfig
from lgtc.algos.runner import make_trainer, train
from lgtc.algos.sac import (
    SACTrainer,
    actor_loss,
    alpha_loss,
    polyak_update,
    soft_q_loss,
    td_target,
)
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.eval.policy import NetPolicy, load_policy
from lgtc.eval.rollout import run_episodes
from lgtc.models import LGTCNet, ModelConfig, PolicyOutput, SoftQNet

ENV = EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=12, kinds_per_consumer=1)
MODEL = ModelConfig(n_kinds=2, feat_dim=16, state_dim=8, encoder_hidden=16, hidden=(32,))


@pytest.fixture
def tiny(tiny_config):
    def make(run_dir, algo: str, total: int = 3 * 64, **sac):
        sac_cfg = SACConfig(buffer_size=100, batch_size=8, learning_starts=24, **sac)
        return tiny_config(run_dir, algo, total, seed=5, sac=sac_cfg)

    return make


def test_squashed_log_prob_matches_the_transformed_distribution():
    gen = torch.Generator().manual_seed(0)
    mean = torch.randn(4, 3, 2, generator=gen, dtype=torch.float64)
    log_std = 0.5 * torch.randn(4, 3, 2, generator=gen, dtype=torch.float64)
    noise = 2 * torch.randn(4, 3, 2, generator=gen, dtype=torch.float64)
    v_max = 2.0
    u, logp = PolicyOutput(mean, log_std).squashed_sample(noise, v_max)
    D = torch.distributions
    ref = D.TransformedDistribution(
        D.Normal(mean, log_std.exp()), [D.TanhTransform(), D.AffineTransform(0.0, v_max)]
    )
    y = v_max * torch.tanh(mean + log_std.exp() * noise)
    assert torch.allclose(logp, ref.log_prob(y).sum(-1), atol=1e-8)
    assert (u.norm(dim=-1) <= v_max).all()
    inside = y.norm(dim=-1) < v_max * 0.999
    assert torch.allclose(u[inside], y[inside])  # the radial clip leaves the ball alone
    pout = PolicyOutput(mean, log_std)
    det = pout.action(v_max, squash=True)
    assert torch.equal(det, pout.squashed_sample(0 * noise, v_max)[0])
    assert torch.equal(pout.action(v_max, squash=True, noise=noise), u)  # one squash, two users


def test_losses_on_a_hand_checked_batch():
    y = td_target(torch.tensor([1.0, 0.5]), torch.tensor([False, True]),
                  torch.tensor([2.0, 3.0]), torch.tensor([-1.0, 4.0]), 0.9, 0.1)  # fmt: skip
    assert torch.allclose(y, torch.tensor([1.0 + 0.9 * (2.0 + 0.1), 0.5]))
    q1, q2 = torch.tensor([1.0, 2.0]), torch.tensor([0.0, 2.0])
    lq, d = soft_q_loss([q1, q2], torch.tensor([1.5, 1.0]))
    assert torch.isclose(lq, torch.tensor((0.25 + 1.0) / 2 + (2.25 + 1.0) / 2))
    assert torch.isclose(d["q_mean"], torch.tensor(1.5))
    logp = torch.tensor([[-1.0, 2.0], [0.5, 9.0]])
    valid = torch.tensor([[True, True], [True, False]])
    la, da = actor_loss(logp, torch.tensor([3.0, 1.0]), valid, 0.1)
    assert torch.isclose(la, torch.tensor(((0.1 * 1.0 - 3.0) / 2 + (0.1 * 0.5 - 1.0) / 1) / 2))
    assert torch.isclose(da["entropy"], torch.tensor(-(-1.0 + 2.0 + 0.5) / 3))
    log_alpha = torch.tensor(0.3, requires_grad=True)
    loss = alpha_loss(log_alpha, logp, valid, target_entropy=-2.0)
    assert torch.isclose(loss, -0.3 * torch.tensor((-3.0 + 0.0 - 1.5) / 3))


def test_polyak_moves_targets_by_exactly_tau():
    torch.manual_seed(0)
    online, target = nn.Linear(4, 3).double(), nn.Linear(4, 3).double()
    before = [p.clone() for p in target.parameters()]
    polyak_update(target, online, 0.005)
    for t, t0, p in zip(target.parameters(), before, online.parameters()):
        assert torch.allclose(t, 0.995 * t0 + 0.005 * p, rtol=0, atol=1e-15)
        assert not torch.equal(t, t0)


@pytest.mark.parametrize("algo", ["vdn-sac", "qmix-sac"])
def test_a_gradient_step_updates_critics_actor_and_targets(tmp_path, tiny, algo):
    tr = make_trainer(tiny(tmp_path, algo))
    assert isinstance(tr, SACTrainer)
    for _ in range(8):
        tr.collect()
    t_before = [p.clone() for p in tr.target.parameters()]
    v_before = [p.clone() for p in tr.value.parameters()]
    pi_before = [p.clone() for p in tr.policy.parameters()]
    d = tr.gradient_step(tr.replay.sample(8, tr.gen))
    assert {"q_loss", "actor_loss", "alpha", "q_mean"} <= set(d)
    tau = tr.cfg.sac.polyak
    for t, t0, p in zip(tr.target.parameters(), t_before, tr.value.parameters()):
        assert torch.allclose(t, (1 - tau) * t0 + tau * p, rtol=0, atol=1e-6)
    assert any(not torch.equal(a, b) for a, b in zip(v_before, tr.value.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(pi_before, tr.policy.parameters()))
    assert all(p.requires_grad for p in tr.value.parameters())  # restored after the actor step


def test_critic_gives_zero_to_disabled_agents():
    torch.manual_seed(1)
    env = ResourceEnv(ENV, batch_size=2, seed=0)
    env.active[0, 1] = False
    q = SoftQNet(replace(MODEL, variant="ippo"))(env.observe(), torch.zeros(2, 3, 2))
    assert q.shape == (2, 3) and q[0, 1] == 0 and (q[1] != 0).all()


def test_critic_is_the_consensus_free_network_with_the_action_in_its_readout():
    torch.manual_seed(2)
    q = SoftQNet(MODEL)  # any variant: the critic is consensus-free
    assert isinstance(q, LGTCNet) and q.cell is None and q.head == "soft_q"
    obs = ResourceEnv(ENV, batch_size=2, seed=1).observe()
    a = torch.rand(2, 3, 2, generator=torch.Generator().manual_seed(0)) - 0.5
    enc = q.encode(obs)
    _, _, y = q._ippo_attention(enc)
    h = torch.cat([*y, enc.delta, enc.pos, a / MODEL.v_max], -1)
    for lin in q.trunk:
        h = torch.tanh(lin(h))
    assert torch.allclose(q(obs, a), q.out(h).squeeze(-1), atol=1e-6)
    assert not torch.allclose(q(obs, a), q(obs, -a))  # the action matters
    with pytest.raises(ValueError, match="soft_q"):
        LGTCNet(replace(MODEL, variant="lgtc"), "soft_q")


@pytest.mark.parametrize("algo", ["vdn-sac", "qmix-sac"])
def test_short_run_end_to_end_writes_a_loadable_policy(tmp_path, tiny, algo):
    tr = train(tiny(tmp_path / algo, algo))
    rows = (tmp_path / algo / "progress.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3 and tr.grad_steps == (3 * 64 - 24) // 4 + 1
    header = rows[0].split(",")
    assert {"q_loss", "actor_loss", "grad_steps"} <= set(header) and "policy_loss" not in header
    net, cfg = load_policy(tmp_path / algo)  # the actor is stored under "policy."
    assert cfg.spec.squash and not net.cfg.has_state
    res = run_episodes(ENV, NetPolicy(net, squash=True), episodes=2, seed=0, batch_size=2)
    assert res["episodes"] == 2 and 0 <= res["demand_satisfied"] <= 1


def test_tuned_temperature_moves(tmp_path, tiny):
    tr = train(tiny(tmp_path, "vdn-sac", total=64, auto_alpha=True, alpha=0.1))
    assert tr.log_alpha.requires_grad and not torch.isclose(tr.alpha, torch.tensor(0.1))


@pytest.mark.parametrize("algo", ["qmix-sac"])
def test_resume_is_bit_identical_in_every_state_tensor(tmp_path, tiny, algo):
    full = train(tiny(tmp_path / "full", algo))
    part = tmp_path / "part"
    train(tiny(part, algo, total=64))
    resumed = train(resume=part, extend_to=3 * 64)
    a, _ = full.state_dict()
    b, _ = resumed.state_dict()
    assert a.keys() == b.keys() and any(k.startswith("replay.") for k in a)
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
