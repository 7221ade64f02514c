"""Exact, batched solution of the assignment problem Eq. QP (docs/semantics.md §3).

For each instance, every active agent ``i`` is assigned one consumer ``a_i`` so that every
consumer gets at least one active agent, minimizing ``l1 + l2`` of Eq. QP::

    l1 = sum_m sum_l (de_ml - sum_{i: a_i = m} so_il)^2
    l2 = sum_i c_{i, a_i},  c_im = dist_im * sum_l so_il + sum_{l: de_ml > 0} so_il / de_ml

Two methods: ``"exact"`` (branch and bound compiled with numba, fast) and ``"scip"`` (the
MIQP solved by SCIP, the reference). Both prove optimality or say they did not.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ._cache import drop_stale_cache
from .problem import METHODS, batch_objective, check_inputs, finish

drop_stale_cache()  # before any kernel is loaded (see _cache)

__all__ = ["METHODS", "AssignResult", "solve_assignment"]


@dataclass(frozen=True)
class AssignResult:
    """Result of ``solve_assignment`` for a batch of ``B`` instances (on the input's device)."""

    assignment: torch.Tensor
    """[B, N] long: consumer index of each agent, -1 for inactive agents."""
    objective: torch.Tensor
    """[B] float64: ``l1 + l2`` of Eq. QP for ``assignment``."""
    optimal: torch.Tensor
    """[B] bool: True when ``assignment`` is proven optimal (then ``gap`` is 0)."""
    gap: torch.Tensor
    """[B] float64: ``objective`` minus a proven lower bound (0 when ``optimal``, > 0 else)."""


def solve_assignment(
    supply: torch.Tensor,
    demand: torch.Tensor,
    dist: torch.Tensor,
    active: torch.Tensor | None = None,
    method: str = "exact",
    time_limit: float | None = None,
) -> AssignResult:
    """Solve Eq. QP exactly for a batch of instances.

    Args:
        supply: ``so`` [B, N, K] >= 0, any float dtype and device.
        demand: ``de`` [B, M, K] >= 0.
        dist: [B, N, M] >= 0, agent-to-consumer (Euclidean) distances.
        active: [B, N] bool, None for all active. Inactive agents (e.g. disabled ones) are left
            out of the problem and get -1.
        method: ``"exact"`` (fast branch and bound) or ``"scip"`` (PySCIPOpt reference).
        time_limit: seconds per instance, None for none. Past it the best assignment found is
            returned with ``optimal`` False and the gap to the best proven lower bound.

    Returns:
        An ``AssignResult``. Computation runs on the CPU in float64; outputs are moved to
        ``supply``'s device.

    Constraints: each active agent serves exactly one consumer, and each consumer gets at least
    one active agent. If there are fewer active agents than consumers, that column constraint
    cannot hold and is dropped (agents still serve one consumer each); with no active agent the
    assignment is all -1, the objective ``sum de^2`` and ``optimal`` True. Several optimal
    assignments may exist (e.g. identical agents); any one of them is returned.

    Raises:
        ValueError / TypeError naming the argument: bad ``method`` (accepted values are
        ``METHODS``), shapes that do not match, NaN or infinite or negative entries, a bad
        ``time_limit``, or active agents with no consumer (M = 0).
    """
    so, de, d, act = check_inputs(supply, demand, dist, active, method, time_limit)
    if method == "exact":
        from .exact import solve_exact

        assign, obj, optimal, gap, _ = solve_exact(so, de, d, act, time_limit)
    else:
        from lgtc.validation import require_extra

        require_extra(
            "pyscipopt", "scip", "method='scip' (the reference solver; 'exact' is the default)"
        )
        from .scip import solve_scip

        assign, proven, lower = solve_scip(so, de, d, act, time_limit)
        obj = batch_objective(so, de, d, assign)
        optimal, gap = finish(obj, proven, lower)
    out = [torch.from_numpy(x) for x in (assign, obj, optimal, gap)]
    if not supply.is_cpu:
        out = [x.to(supply.device) for x in out]
    return AssignResult(*out)
