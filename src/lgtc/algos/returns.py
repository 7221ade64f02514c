"""Returns and advantages as pure functions (GAE, Schulman et al. 2016).

``terminated`` and ``truncated`` are kept apart: a termination cuts the bootstrap
(``V(s_{t+1}) = 0``), a truncation keeps it (the episode was cut, the state was not terminal)
but still stops the advantage recursion, since the next stored step belongs to a new episode.
"""

from __future__ import annotations

import torch


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    gamma: float = 0.99,
    lam: float = 0.95,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation over a rollout, time first.

    Args:
        rewards: ``[T, ...]`` reward of each transition (e.g. ``[T, B, N]`` per agent).
        values: ``[T, ...]`` ``V(s_t)``.
        next_values: ``[T, ...]`` ``V(s_{t+1})`` of the observation that followed step ``t``
            (for a truncated step: the final observation, before any reset).
        terminated: ``[T, ...]`` bool, broadcastable to ``rewards`` (e.g. ``[T, B, 1]``).
        truncated: ``[T, ...]`` bool, broadcastable to ``rewards``.

    Returns:
        ``(advantages, returns)``, both shaped like ``rewards``; ``returns = advantages + values``.

    ``delta_t = r_t + gamma (1 - term_t) V(s_{t+1}) - V(s_t)``,
    ``A_t = delta_t + gamma lam (1 - term_t)(1 - trunc_t) A_{t+1}``.
    """
    if not (rewards.shape == values.shape == next_values.shape):
        raise ValueError(
            f"rewards, values and next_values must have one shape, got {tuple(rewards.shape)}, "
            f"{tuple(values.shape)}, {tuple(next_values.shape)}"
        )
    if not (0.0 <= gamma <= 1.0 and 0.0 <= lam <= 1.0):
        raise ValueError(f"gamma={gamma} and lam={lam} must lie in [0, 1]")
    not_term = 1.0 - terminated.to(rewards.dtype)
    cont = not_term * (1.0 - truncated.to(rewards.dtype))
    delta = rewards + gamma * not_term * next_values - values
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        last = delta[t] + gamma * lam * cont[t] * last
        adv[t] = last
    return adv, adv + values
