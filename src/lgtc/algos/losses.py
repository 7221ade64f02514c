"""PPO losses as pure functions returning their terms and diagnostics (paper §III.C).

Each agent has its own advantage and value (IPPO); parameters are shared across agents, so the
per-agent terms are averaged over all (time, env, agent) samples that are valid.
"""

from __future__ import annotations

import torch


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``x`` over the samples where ``mask`` (bool, ``x``'s shape) is true; all of
    them when ``mask`` is None; 0 when none is."""
    if mask is None:
        return x.mean()
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def clipped_surrogate(
    logp: torch.Tensor,
    logp_old: torch.Tensor,
    adv: torch.Tensor,
    clip: float = 0.2,
    mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Clipped PPO policy loss ``-E[min(r A, clip(r, 1-eps, 1+eps) A)]`` (paper's ``J_pi``).

    All inputs share one shape; ``mask`` (bool) selects valid samples (e.g. active agents).
    Returns the loss and diagnostics: ``approx_kl`` (the unbiased ``(r - 1) - log r``
    estimator), ``clip_frac`` (share of samples where clipping changed the objective) and
    ``ratio_mean``.
    """
    log_ratio = logp - logp_old
    ratio = log_ratio.exp()
    unclipped = ratio * adv
    clipped = ratio.clamp(1.0 - clip, 1.0 + clip) * adv
    loss = -masked_mean(torch.minimum(unclipped, clipped), mask)
    with torch.no_grad():
        diag = {
            "approx_kl": masked_mean((ratio - 1.0) - log_ratio, mask),
            "clip_frac": masked_mean((clipped < unclipped).to(adv.dtype), mask),
            "ratio_mean": masked_mean(ratio, mask),
        }
    return loss, diag


def value_loss(
    value: torch.Tensor,
    returns: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Squared error ``E[(V - (A + V_old))^2]`` (paper's ``J_V``; ``returns = A + V_old``).

    Returns the loss and ``explained_variance`` ``1 - Var[R - V] / Var[R]`` over valid samples.
    """
    loss = masked_mean((value - returns).pow(2), mask)
    with torch.no_grad():
        v, r = (value, returns) if mask is None else (value[mask], returns[mask])
        var_r = r.var(unbiased=False) if r.numel() > 1 else r.new_tensor(0.0)
        ev = 1.0 - (r - v).var(unbiased=False) / var_r if var_r > 0 else r.new_tensor(float("nan"))
    return loss, {"explained_variance": ev}


def attention_imitation(
    xi: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Cross-entropy of the attention on a teacher's choice of consumer,
    ``E[-log Xi_{i, a_i}]`` over the valid samples that have a target (``a_i >= 0``).

    Args:
        xi: ``[..., N, M]`` attention probabilities (rows sum to 1).
        target: ``[..., N]`` long, the teacher's consumer per agent, ``-1`` for none.
        mask: ``[..., N]`` bool (e.g. active agents), or None.

    Returns the loss and ``agreement``, the share of those samples whose most attended
    consumer is the teacher's.
    """
    has = target >= 0
    m = has if mask is None else has & mask
    picked = xi.gather(-1, target.clamp_min(0).unsqueeze(-1)).squeeze(-1)
    loss = masked_mean(-picked.clamp_min(1e-8).log(), m)
    with torch.no_grad():
        agree = masked_mean((xi.argmax(-1) == target).to(xi.dtype), m)
    return loss, {"agreement": agree}


def action_imitation(
    mean: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None, scale: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Squared error of the policy's mean velocity to a teacher's, ``|mu - u*|^2 / scale^2``,
    averaged separately over the samples where the teacher moves (``|u*| > 0.05 scale``) and
    where it holds still, then the two averages averaged: most of the expert's actions are
    near zero, and a plain mean would mostly teach standing still.

    Args:
        mean: ``[..., N, n]`` the policy's mean action (before the velocity clip).
        target: ``[..., N, n]`` the teacher's action.
        mask: ``[..., N]`` bool (e.g. active agents), or None.
        scale: the speed that normalizes the error (``v_max``).

    Returns the loss and ``moving_share``, the share of the valid samples in which the
    teacher moves.
    """
    err = ((mean - target) ** 2).sum(-1) / scale**2  # [..., N]
    moving = target.norm(dim=-1) > 0.05 * scale
    m = torch.ones_like(moving) if mask is None else mask
    parts = [masked_mean(err, sel) for sel in (m & moving, m & ~moving) if sel.any()]
    loss = torch.stack(parts).mean() if parts else err.sum() * 0.0
    with torch.no_grad():
        share = masked_mean(moving.to(err.dtype), m)
    return loss, {"moving_share": share}


def normalize_advantages(adv: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Zero-mean, unit-std advantages over the valid samples (standard PPO practice)."""
    if mask is None:
        return (adv - adv.mean()) / (adv.std(unbiased=False) + 1e-8)
    a = adv[mask]
    return (adv - a.mean()) / (a.std(unbiased=False) + 1e-8)
