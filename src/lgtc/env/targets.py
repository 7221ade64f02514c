"""The observable greedy target: the nearest consumer that still wants a kind the agent carries.

Used by the scripted heuristic (``lgtc.control.heuristic``) and, with
``RewardConfig.assign_target = "nearest"``, as the target of ``rw_id`` instead of the Eq. QP
assignment (docs/design.md: the policy can infer this target from its own observation, the
assignment it can infer for only about 78 % of agents at reset).
"""

from __future__ import annotations

import torch


def nearest_wanting(
    pos: torch.Tensor,
    supply: torch.Tensor,
    consumer_pos: torch.Tensor,
    radius: torch.Tensor,
    outstanding: torch.Tensor,
    demand0: torch.Tensor,
    persistent: torch.Tensor,
    active: torch.Tensor,
    tol: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Target consumer ``[B, N]`` (long) and whether there is one ``[B, N]`` (bool).

    Agent i considers the consumers m with outstanding demand (``> tol``) on a kind it carries.
    A persistent kind's outstanding demand drops while the agent itself covers it, so an agent
    *inside* the area of a consumer that demands (``demand0``) one of its persistent kinds also
    counts that consumer (else it would leave, the demand would return, and it would oscillate).

    Args:
        pos: ``[B, N, n]``; supply: ``[B, N, K]``; consumer_pos: ``[B, M, n]``; radius:
            ``[B, M]``; outstanding: ``[B, M, K]`` de(t); demand0: ``[B, M, K]`` the initial
            demands; persistent: ``[K]`` bool; active: ``[B, N]`` bool.
    """
    carries = supply > tol  # [B, N, K]
    wants = outstanding > tol  # [B, M, K]
    match = (carries.unsqueeze(2) & wants.unsqueeze(1)).any(-1)  # [B, N, M]
    dist = (pos.unsqueeze(2) - consumer_pos.unsqueeze(1)).norm(dim=-1)  # [B, N, M]
    inside = dist <= radius.unsqueeze(1)
    serving = (carries & persistent).unsqueeze(2) & (demand0 > tol).unsqueeze(1)  # [B, N, M, K]
    match = match | (serving.any(-1) & inside)
    target = dist.masked_fill(~match, float("inf")).argmin(-1)  # [B, N]
    return target, match.any(-1) & active
