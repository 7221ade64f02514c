"""Contraction rate of Theorem 1 and the regularizer Pi (paper §III.C, docs/semantics.md §5).

Jacobian of the LGTC ODE w.r.t. the state (gate f treated as an input, as in Theorem 1):
``J = -(diag(tau + f) + Abar (x) S)``. Its infinity log-norm is, entry (agent i, feature q),

    mu_inf(J) = max_{i,q} [ -(tau_q + f_iq) - S_ii Abar_qq + sum_{(j,r) != (i,q)} |S_ij Abar_qr| ]

and with ``S_ii = 0`` (no self-loops, ``D^-1 A``) the rate ``c = -mu_inf(J)`` is

    c = min_{i,q} c_iq,    c_iq = tau_q + f_iq - d_i a_q,    d_i = sum_j |S_ij|,  a_q = sum_r |Abar_qr|.

This is the paper's ``mu_inf(diag(tau) + A^T (x) S + diag(f))`` with the sign written so that
``c > 0`` means contraction. Guarantee (same f and S along both trajectories, any switching):
``||dx(t)||_inf <= exp(-int_0^t c) ||dx(0)||_inf``. For the fused Euler step of ``lgtc_cell``
the guaranteed per-unfold factor is ``rho_iq = (1 + h d_i a_q) / (1 + h (tau_q + f_iq))``, i.e.
the discrete rate ``c_h = min_{i,q} [log(1 + h(tau_q + f_iq)) - log(1 + h d_i a_q)] / h``,
with ``0 < c_h <= c`` when ``c > 0`` and ``c_h -> c`` as ``h -> 0``. Both are upper bounds on
how slowly differences may decay: the measured rate (``-log`` of the ratio of distances, per
unit time) is at least ``c_h``; it is larger when the triangle inequality is loose.

Pi (docs/semantics.md §5 [choice]: grows as the conditions are approached or violated), with
``sp(z) = softplus(beta z) / beta``:

    Pi = mean_{b, i active, q} sp(m_c - c_iq) + mean_q sp(m_tau - tau_q)

``c_iq`` from the batch's gates and graphs when given, else the parameter-only worst case
``tau_q - a_q`` (``f = 0``, ``d_i = 1``). Pi is below ``log(2)/beta`` per term when every
``c_iq >= m_c``, tends to 0 exponentially as the margins grow, and grows linearly as they
shrink below ``m``; it is smooth in the parameters (and in ``f``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F_

from lgtc.models.graph import out_degree_weight
from lgtc.models.lgtc_cell import LGTCCell


def leak_and_coupling(cell: LGTCCell) -> tuple[torch.Tensor, torch.Tensor]:
    """``(tau [F], a [F])`` with ``a_q = sum_r |Abar_qr|``."""
    abar = cell.coupling()
    return cell.leak(abar), abar.abs().sum(dim=-1)


def rate_entries(
    cell: LGTCCell,
    f: torch.Tensor,
    degree: torch.Tensor,
    step: float | None = None,
) -> torch.Tensor:
    """Per-entry rates ``c_iq`` (continuous, ``step=None``) or ``c_h,iq`` (fused Euler step h).

    Args:
        f: ``[..., N, F]`` gates (>= 0).
        degree: ``[..., N]``, ``d_i = sum_j |S_ij|``.
        step: h for the discrete rate of one unfold, or None for the continuous rate.

    Returns:
        ``[..., N, F]``.
    """
    tau, a = leak_and_coupling(cell)
    da = degree.unsqueeze(-1) * a
    if step is None:
        return tau + f - da
    return (torch.log1p(step * (tau + f)) - torch.log1p(step * da)) / step


def contraction_rate(
    cell: LGTCCell,
    f: torch.Tensor,
    S: torch.Tensor,
    active: torch.Tensor | None = None,
    step: float | None = None,
) -> torch.Tensor:
    """Contraction rate of Theorem 1 per environment: ``min`` over active agents and features.

    Args:
        f: ``[B, N, F]`` gates in use (e.g. ``aux.f``).
        S: ``[B, N, N]`` support in use (masked).
        active: ``[B, N]`` bool; disabled agents are excluded (their state is held at 0).
        step: None for the continuous ``c``; h for the fused-Euler rate ``c_h`` (per unit ODE
            time, so ``||dx||`` shrinks at least by ``exp(-h c_h)`` per unfold).

    Returns:
        ``[B]`` (``+inf`` for an env without active agents).
    """
    c = rate_entries(cell, f, out_degree_weight(S), step)
    if active is not None:
        c = c.masked_fill(~active.unsqueeze(-1), float("inf"))
    return c.flatten(start_dim=-2).amin(dim=-1)


def parameter_rate(cell: LGTCCell) -> torch.Tensor:
    """Worst case over graphs (``d_i <= 1``) and gates (``f >= 0``): ``min_q (tau_q - a_q)``.

    Scalar; ``>= min softplus(tau_raw) > 0`` when the leak dominates the coupling.
    """
    tau, a = leak_and_coupling(cell)
    return (tau - a).min()


def _sp(z: torch.Tensor, beta: float) -> torch.Tensor:
    return F_.softplus(beta * z) / beta


def contraction_penalty(
    cell: LGTCCell,
    f: torch.Tensor | None = None,
    degree: torch.Tensor | None = None,
    active: torch.Tensor | None = None,
    rate_margin: float = 0.1,
    tau_margin: float = 0.0,
    sharpness: float = 10.0,
) -> torch.Tensor:
    """Regularizer Pi (scalar, differentiable), see the module docstring.

    Args:
        f: ``[..., N, F]`` gates of a batch (``aux.f``), or None for the parameter-only bound.
        degree: ``[..., N]`` ``d_i`` of the batch's graphs (``aux.degree``); needed with f.
        active: ``[..., N]`` bool; disabled agents do not count.
        rate_margin: m_c. tau_margin: m_tau. sharpness: beta.
    """
    tau, a = leak_and_coupling(cell)
    if f is None:
        rate_term = _sp(rate_margin - (tau - a), sharpness).mean()
    else:
        if degree is None:
            raise ValueError("contraction_penalty: degree is required together with f")
        c = tau + f - degree.unsqueeze(-1) * a
        pen = _sp(rate_margin - c, sharpness)
        if active is None:
            rate_term = pen.mean()
        else:
            w = active.unsqueeze(-1).to(pen.dtype).expand_as(pen)
            rate_term = (pen * w).sum() / w.sum().clamp(min=1.0)
    return rate_term + _sp(tau_margin - tau, sharpness).mean()
