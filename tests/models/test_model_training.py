"""Gradients through long unrolls and the regularizer Pi."""

from __future__ import annotations

import itertools

import torch
from lgtc_testkit import random_obs

from lgtc.env.obs import Obs
from lgtc.models import LGTCCell, LGTCNet, ModelConfig, contraction_penalty


def _stack(obs_list: list[Obs]) -> Obs:
    return Obs.stack(obs_list)


def test_finite_gradients_through_100_unrolled_steps() -> None:
    gen = torch.Generator().manual_seed(0)
    T, B, N, M = 100, 2, 6, 3
    torch.manual_seed(0)
    cfg = ModelConfig(state_dim=16, feat_dim=16, hidden=(32, 32), unfolds=2)
    seq = _stack([random_obs(B, N, M, gen=gen, dtype=torch.float32, radius=0.9) for _ in range(T)])
    for head in ("policy", "value", "vector_value"):
        net = LGTCNet(cfg, head)
        out, x_last, aux = net.forward_sequence(seq)
        main = out.mean.square().sum() + out.log_std.sum() if head == "policy" else out.sum()
        # a loss on the last step only: its gradient w.r.t. the early state-path goes 100 deep
        last = out.mean[-1].sum() if head == "policy" else out[-1].sum()
        (main + last + x_last.sum() + 0.1 * net.regularizer(aux)).backward()
        grads = {n: p.grad for n, p in net.named_parameters()}
        assert all(g is not None and torch.isfinite(g).all() for g in grads.values()), head
        for name in (
            "cell.A",
            "cell.A0",
            "cell.A1",
            "cell.tau_raw",
            "cell.bf_raw",
            "cell.gate.weight",
        ):
            assert grads[name].abs().sum() > 0, (head, name)


def test_gradient_reaches_the_first_step() -> None:
    """d x(100) / d x(0) is finite and non-zero (the ODE contracts, it does not vanish at h)."""
    gen = torch.Generator().manual_seed(1)
    T, B, N, M = 100, 1, 5, 2
    torch.manual_seed(1)
    cfg = ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=1, ode_step=0.05)
    net = LGTCNet(cfg, "value").double()
    seq = _stack([random_obs(B, N, M, gen=gen, radius=0.9) for _ in range(T)])
    x0 = torch.zeros(B, N, 8, dtype=torch.float64, requires_grad=True)
    _, x_last, _ = net.forward_sequence(seq, x0)
    (g,) = torch.autograd.grad(x_last.sum(), x0)
    assert torch.isfinite(g).all() and g.abs().max() > 1e-8


def _literal_cell(coupling: float, tau_raw: float) -> LGTCCell:
    cell = LGTCCell(8, 6, 0.25, 1, leak_dominates_coupling=False).double()
    with torch.no_grad():
        cell.A.copy_(torch.eye(6, dtype=torch.float64) * coupling)
        cell.tau_raw.fill_(tau_raw)
    return cell


def test_penalty_is_small_with_margin_and_grows_with_violation() -> None:
    f = torch.zeros(1, 4, 6, dtype=torch.float64)
    deg = torch.ones(1, 4, dtype=torch.float64)
    # tau = softplus(3) ~ 3.05, a = coupling^2: rate = 3.05 - a
    values = []
    for coupling in (0.0, 0.5, 1.0, 1.5, 1.7, 2.0, 3.0):
        cell = _literal_cell(coupling, 3.0)
        values.append(
            (
                contraction_penalty(cell, f, deg, rate_margin=0.1, sharpness=10.0).item(),
                contraction_penalty(cell, rate_margin=0.1, sharpness=10.0).item(),
            )
        )
    data, param = zip(*values)
    assert data[0] < 1e-6 and data[1] < 1e-6  # rate >= 2.8 >> margin
    assert all(b > a for a, b in itertools.pairwise(data[2:]))  # strictly growing
    assert data[-1] > 5.0  # rate ~ -6: linear growth
    assert torch.allclose(torch.tensor(data), torch.tensor(param))  # f = 0, d = 1: same thing


def test_penalty_is_differentiable_and_its_gradient_restores_the_conditions() -> None:
    cell = _literal_cell(2.0, -2.0)  # a = 4 > tau ~ 0.13: violated
    f = torch.zeros(1, 4, 6, dtype=torch.float64)
    deg = torch.ones(1, 4, dtype=torch.float64)
    opt = torch.optim.SGD(cell.parameters(), lr=0.5)
    first = None
    for _ in range(100):
        opt.zero_grad()
        pen = contraction_penalty(cell, f, deg)
        pen.backward()
        assert torch.isfinite(cell.A.grad).all() and cell.A.grad.abs().sum() > 0
        assert cell.tau_raw.grad.abs().sum() > 0
        first = pen.item() if first is None else first
        opt.step()
    assert pen.item() < 0.05 * first
    tau, a = cell.leak(), cell.coupling().abs().sum(-1)
    assert (tau - a).min() > 0


def test_penalty_with_default_parameterization_is_small_at_init() -> None:
    torch.manual_seed(0)
    net = LGTCNet(ModelConfig())
    gen = torch.Generator().manual_seed(2)
    obs = random_obs(4, 10, 4, gen=gen, dtype=torch.float32)
    _, _, aux = net(obs)
    assert net.regularizer(aux).item() < 1e-2
    assert net.regularizer().item() < 1e-2
    assert LGTCNet(ModelConfig(variant="ippo")).regularizer().item() == 0.0


def test_penalty_ignores_disabled_agents() -> None:
    cell = _literal_cell(1.0, 3.0)
    f = torch.zeros(1, 3, 6, dtype=torch.float64)
    f[0, 2] = -100.0  # a nonsense gate on a disabled agent
    deg = torch.ones(1, 3, dtype=torch.float64)
    active = torch.tensor([[True, True, False]])
    ref = contraction_penalty(cell, f[:, :2], deg[:, :2])
    assert torch.allclose(contraction_penalty(cell, f, deg, active), ref)
