"""GAE and the PPO losses against hand-computed cases and a reference loop."""

from __future__ import annotations

import pytest
import torch

from lgtc.algos.losses import clipped_surrogate, normalize_advantages, value_loss
from lgtc.algos.returns import gae

R = torch.tensor([1.0, 2.0, 3.0])
V = torch.tensor([0.5, 1.0, 1.5])
NV = torch.tensor([1.0, 1.5, 2.0])
F = torch.zeros(3, dtype=torch.bool)


def test_gae_hand_computed_no_episode_end():
    adv, ret = gae(R, V, NV, F, F, gamma=0.5, lam=0.5)
    # delta = [1.0, 1.75, 2.5]; A_t = delta_t + 0.25 A_{t+1}
    assert adv.tolist() == pytest.approx([1.59375, 2.375, 2.5])
    assert ret.tolist() == pytest.approx((adv + V).tolist())


def test_gae_truncation_bootstraps_but_cuts_recursion():
    trunc = torch.tensor([False, True, False])
    adv, _ = gae(R, V, NV, F, trunc, gamma=0.5, lam=0.5)
    assert adv.tolist() == pytest.approx([1.4375, 1.75, 2.5])


def test_gae_termination_cuts_bootstrap():
    term = torch.tensor([False, True, False])
    adv, _ = gae(R, V, NV, term, F, gamma=0.5, lam=0.5)
    # delta_1 = 2 - 1 = 1.0 (no V(s_2)); A_0 = 1 + 0.25 * 1
    assert adv.tolist() == pytest.approx([1.25, 1.0, 2.5])


def _gae_loop(r, v, nv, term, trunc, gamma, lam):
    T, B = r.shape
    adv = torch.zeros(T, B, dtype=torch.float64)
    for b in range(B):
        running = 0.0
        for t in reversed(range(T)):
            boot = 0.0 if term[t, b] else nv[t, b].item()
            delta = r[t, b].item() + gamma * boot - v[t, b].item()
            carry = 0.0 if (term[t, b] or trunc[t, b]) else running
            running = delta + gamma * lam * carry
            adv[t, b] = running
    return adv


def test_gae_matches_loop_with_random_ends():
    g = torch.Generator().manual_seed(0)
    T, B = 40, 5
    r, v, nv = (torch.randn(T, B, generator=g, dtype=torch.float64) for _ in range(3))
    term = torch.rand(T, B, generator=g) < 0.05
    trunc = (torch.rand(T, B, generator=g) < 0.05) & ~term
    adv, _ = gae(r, v, nv, term, trunc, 0.99, 0.95)
    assert torch.allclose(adv, _gae_loop(r, v, nv, term, trunc, 0.99, 0.95), atol=1e-12)
    # Broadcast over agents: [T, B, N] rewards with [T, B, 1] flags.
    adv3, _ = gae(
        r[..., None].expand(T, B, 3),
        v[..., None].expand(T, B, 3),
        nv[..., None].expand(T, B, 3),
        term[..., None],
        trunc[..., None],
    )
    assert torch.allclose(adv3[..., 1], adv, atol=1e-12)


def test_policy_loss_at_ratio_one_is_minus_mean_advantage():
    g = torch.Generator().manual_seed(1)
    adv = torch.randn(100, generator=g)
    logp = torch.randn(100, generator=g)
    loss, diag = clipped_surrogate(logp, logp.clone(), adv, 0.2)
    assert loss.item() == pytest.approx(-adv.mean().item(), abs=1e-6)
    assert diag["clip_frac"].item() == 0.0
    assert diag["approx_kl"].item() == pytest.approx(0.0, abs=1e-7)


def test_clipping_activates_where_it_should():
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0])
    ratio = torch.tensor([1.5, 0.5, 1.5, 0.5])
    logp_old = torch.zeros(4)
    loss, diag = clipped_surrogate(ratio.log(), logp_old, adv, 0.2)
    # A > 0: min(1.5, 1.2) = 1.2 (clipped), min(0.5, 0.8)= 0.5; A < 0: min(-1.5, -1.2) = -1.5,
    # min(-0.5, -0.8) = -0.8 (clipped).
    assert loss.item() == pytest.approx(-(1.2 + 0.5 - 1.5 - 0.8) / 4)
    assert diag["clip_frac"].item() == pytest.approx(0.5)
    # Gradient flows only through the unclipped samples.
    lp = ratio.log().requires_grad_()
    clipped_surrogate(lp, logp_old, adv, 0.2)[0].backward()
    assert (lp.grad != 0).tolist() == [False, True, True, False]


def test_masked_losses_ignore_invalid_samples():
    adv = torch.tensor([1.0, 100.0])
    lp = torch.zeros(2)
    mask = torch.tensor([True, False])
    loss, _ = clipped_surrogate(lp, lp, adv, 0.2, mask)
    assert loss.item() == pytest.approx(-1.0)
    vl, d = value_loss(
        torch.tensor([1.0, 5.0, 0.0]),
        torch.tensor([2.0, 3.0, 9.0]),
        torch.tensor([True, True, False]),
    )
    assert vl.item() == pytest.approx((1 + 4) / 2)
    assert d["explained_variance"].item() == pytest.approx(1 - 2.25 / 0.25)
    n = normalize_advantages(torch.tensor([1.0, 3.0, 1000.0]), torch.tensor([True, True, False]))
    assert n[:2].tolist() == pytest.approx([-1.0, 1.0], abs=1e-6)
