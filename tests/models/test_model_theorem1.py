"""Theorem 1 (paper §III.B): the state stays in [-1, 1] and trajectories contract at rate c."""

from __future__ import annotations

import math

import pytest
import torch
from lgtc_testkit import net64, random_cell, random_obs, random_support, randomize_

from lgtc.models import LGTCCell, ModelConfig, contraction_rate, parameter_rate, rate_entries
from lgtc.models.graph import out_degree_weight

STEPS = 1000


def _gate(B: int, N: int, F: int, gen: torch.Generator) -> torch.Tensor:
    """Random non-negative gates, sometimes large, sometimes exactly zero."""
    f = torch.rand(B, N, F, generator=gen, dtype=torch.float64)
    f = f * torch.exp(4 * torch.rand(B, N, 1, generator=gen, dtype=torch.float64) - 2)
    return f * (torch.rand(B, N, F, generator=gen) < 0.7)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("h", [0.05, 0.5, 5.0])
def test_cell_state_stays_in_unit_box(seed: int, h: float) -> None:
    gen = torch.Generator().manual_seed(seed)
    B, N, F = 4, 9, 12
    cell = random_cell(gen, F=F, h=h, coupling=2.0)
    x = torch.rand(B, N, F, generator=gen, dtype=torch.float64) * 2 - 1
    x[0] = 1.0  # start on a corner of the box
    x[1] = -1.0
    with torch.no_grad():
        for _ in range(STEPS):
            x = cell.ode_step(x, random_support(B, N, gen), _gate(B, N, F, gen))
            assert x.abs().max() <= 1.0


@pytest.mark.parametrize("encoder", ["paper", "relative"])
def test_net_state_stays_in_unit_box_with_random_params_and_inputs(encoder: str) -> None:
    gen = torch.Generator().manual_seed(3)
    B, N, M = 3, 8, 3
    net = net64(ModelConfig(state_dim=16, feat_dim=16, hidden=(32,), unfolds=2, encoder=encoder))
    randomize_(net, gen, scale=1.5)
    x = torch.rand(B, N, 16, generator=gen, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        for _ in range(STEPS):
            obs = random_obs(B, N, M, gen=gen, radius=0.9)  # new graph every step
            _, x, _ = net(obs, x)
            assert x.abs().max() <= 1.0


def test_float32_state_stays_in_unit_box() -> None:
    gen = torch.Generator().manual_seed(4)
    cell = random_cell(gen, F=12, h=1.0, coupling=2.0).float()
    x = torch.ones(2, 9, 12)
    with torch.no_grad():
        for _ in range(STEPS):
            f = _gate(2, 9, 12, gen).float()
            x = cell.ode_step(x, random_support(2, 9, gen).float(), f)
            assert x.abs().max() <= 1.0


@pytest.mark.parametrize("seed", [0, 1])
def test_trajectories_contract_at_the_reported_rate(seed: int) -> None:
    """||dx(t)|| <= exp(-int c_h) ||dx(0)|| with c_h the rate ``contraction_rate`` reports."""
    gen = torch.Generator().manual_seed(10 + seed)
    B, N, F, h = 3, 8, 12, 0.2
    cell = random_cell(gen, F=F, h=h, coupling=1.5)
    with torch.no_grad():
        cell.tau_raw.uniform_(-1.0, 1.0, generator=gen)  # min rate ~ softplus(-1) = 0.31
    xa = torch.rand(B, N, F, generator=gen, dtype=torch.float64) * 2 - 1
    xb = torch.rand(B, N, F, generator=gen, dtype=torch.float64) * 2 - 1
    d0 = (xa - xb).abs().amax(dim=(1, 2))
    log_bound = torch.zeros(B, dtype=torch.float64)
    with torch.no_grad():
        for t in range(STEPS):
            S, f = random_support(B, N, gen), _gate(B, N, F, gen)
            c_h = contraction_rate(cell, f, S, step=h)
            c = contraction_rate(cell, f, S)
            assert (c_h > 0).all() and (c_h <= c + 1e-12).all()
            log_bound -= h * c_h
            xa, xb = cell.ode_step(xa, S, f), cell.ode_step(xb, S, f)
            dist = (xa - xb).abs().amax(dim=(1, 2))
            bound = torch.exp(log_bound) * d0
            assert (dist <= bound * (1 + 1e-9) + 1e-300).all(), t
    assert (torch.exp(log_bound) < 1e-6).all()  # the bound says something


def test_continuous_rate_matches_log_norm_of_jacobian() -> None:
    """c = -mu_inf(J) with J the Jacobian of the ODE w.r.t. vec(x) (f fixed), by autograd."""
    gen = torch.Generator().manual_seed(5)
    B, N, F = 1, 5, 4
    cell = random_cell(gen, G=6, F=F, coupling=1.5)
    S = random_support(B, N, gen, radius=1.5)
    f = _gate(B, N, F, gen)
    x = torch.rand(B, N, F, generator=gen, dtype=torch.float64)
    J = torch.autograd.functional.jacobian(lambda z: cell.rhs(z, S, f), x)
    J = J.reshape(N * F, N * F)
    mu = (J.diagonal() + J.abs().sum(1) - J.diagonal().abs()).max()
    c = contraction_rate(cell, f, S)
    assert torch.allclose(c, -mu, atol=1e-12)


def test_discrete_rate_tends_to_continuous_rate_as_h_shrinks() -> None:
    gen = torch.Generator().manual_seed(6)
    cell = random_cell(gen, F=12, coupling=1.0)
    S, f = random_support(2, 8, gen), _gate(2, 8, 12, gen)
    c = contraction_rate(cell, f, S)
    prev = None
    for h in (1.0, 0.1, 0.01, 1e-4):
        c_h = contraction_rate(cell, f, S, step=h)
        assert (c_h <= c + 1e-12).all()
        if prev is not None:
            assert (c_h >= prev - 1e-12).all()
        prev = c_h
    assert torch.allclose(prev, c, rtol=1e-3)


def test_rate_is_positive_by_construction_and_disabled_agents_excluded() -> None:
    gen = torch.Generator().manual_seed(7)
    cell = random_cell(gen, F=12, coupling=3.0)
    assert parameter_rate(cell) > 0
    S, f = random_support(2, 6, gen), torch.zeros(2, 6, 12, dtype=torch.float64)
    active = torch.ones(2, 6, dtype=torch.bool)
    active[1, :] = False
    c = contraction_rate(cell, f, S, active)
    assert c[0] > 0 and math.isinf(c[1].item())
    ent = rate_entries(cell, f, out_degree_weight(S))
    assert torch.allclose(c[0], ent[0].min())


def test_literal_parameterization_can_leave_the_box() -> None:
    """Why the default ties tau to the coupling: with tau = softplus(raw) alone, tau >= 0 is not
    enough (two neighbours, anti-consensus mode grows when a > tau + f)."""
    cell = LGTCCell(2, 1, 0.5, 1, leak_dominates_coupling=False).double()
    with torch.no_grad():
        cell.A.fill_(2.0)  # Abar = 4
        cell.tau_raw.fill_(-5.0)  # tau ~ 0.007
    S = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]], dtype=torch.float64)
    x = torch.tensor([[[0.5], [-0.5]]], dtype=torch.float64)
    f = torch.zeros(1, 2, 1, dtype=torch.float64)
    with torch.no_grad():
        for _ in range(20):
            x = cell.ode_step(x, S, f)
    assert x.abs().max() > 1.0
    assert parameter_rate(cell) < 0
    assert contraction_rate(cell, f, S) < 0


@pytest.mark.parametrize("encoder", ["paper", "relative"])
def test_net_contraction_with_a_single_consumer(encoder: str) -> None:
    """Full network, M = 1 (the selection, hence f, is the same along both trajectories):
    the distance of two states driven by the same observations obeys the reported bound."""
    gen = torch.Generator().manual_seed(8)
    B, N, T = 2, 7, 300
    cfg = ModelConfig(
        state_dim=16, feat_dim=16, hidden=(32,), unfolds=2, ode_step=0.3, encoder=encoder
    )
    net = net64(cfg, seed=1)
    xa = torch.rand(B, N, 16, generator=gen, dtype=torch.float64) * 2 - 1
    xb = -xa
    d0 = (xa - xb).abs().amax(dim=(1, 2))
    log_bound = torch.zeros(B, dtype=torch.float64)
    with torch.no_grad():
        for _ in range(T):
            obs = random_obs(B, N, 1, gen=gen, radius=0.9)
            _, xa, aux_a = net(obs, xa)
            _, xb, aux_b = net(obs, xb)
            assert torch.equal(aux_a.f, aux_b.f)
            # both unfolds of the step use this gate (M = 1): U * h * c_h per env step
            log_bound -= cfg.ode_time_per_step * net.contraction_rate(aux_a, obs)
            dist = (xa - xb).abs().amax(dim=(1, 2))
            assert (dist <= torch.exp(log_bound) * d0 * (1 + 1e-9) + 1e-300).all()
