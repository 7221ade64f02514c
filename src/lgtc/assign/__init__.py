"""Exact, batched solution of the assignment problem Eq. QP (docs/semantics.md §3).

For each instance, every active agent ``i`` is assigned one consumer ``a_i`` so that every
consumer gets at least one active agent, minimizing ``l1 + l2`` of Eq. QP::

    l1 = sum_m sum_l (de_ml - sum_{i: a_i = m} so_il)^2
    l2 = sum_i c_{i, a_i},  c_im = dist_im * sum_l so_il + sum_{l: de_ml > 0} so_il / de_ml

Methods: ``"exact"`` (branch and bound compiled with numba, fast up to a few tens of agents),
``"scip"`` (the MIQP solved by SCIP, the reference), ``"bounded"`` (heuristic plus a proven
lower bound in a time limit, for hundreds to thousands of agents; ``bounded``) and ``"auto"``
("exact" up to ``exact_max_agents`` active agents, "bounded" above). Each says whether its
answer is proven optimal and, if not, its gap to a proven lower bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ._cache import drop_stale_cache
from .problem import AUTO_EXACT_MAX_AGENTS, METHODS, batch_objective, check_inputs, finish

drop_stale_cache()  # before any kernel is loaded (see _cache)

__all__ = ["AUTO_EXACT_MAX_AGENTS", "METHODS", "AssignResult", "solve_assignment"]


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
    rel_gap: float = 1e-3,
    exact_max_agents: int = AUTO_EXACT_MAX_AGENTS,
    start: torch.Tensor | None = None,
) -> AssignResult:
    """Solve Eq. QP for a batch of instances (proven optimal, or with a proven gap).

    Args:
        supply: ``so`` [B, N, K] >= 0, any float dtype and device.
        demand: ``de`` [B, M, K] >= 0.
        dist: [B, N, M] >= 0, agent-to-consumer (Euclidean) distances.
        active: [B, N] bool, None for all active. Inactive agents (e.g. disabled ones) are left
            out of the problem and get -1.
        method: ``"exact"`` (fast branch and bound), ``"scip"`` (PySCIPOpt reference),
            ``"bounded"`` (heuristic and lower bound) or ``"auto"`` (per instance: "exact" with
            at most ``exact_max_agents`` active agents, else "bounded").
        time_limit: seconds per instance, None for none. Past it the best assignment found is
            returned with ``optimal`` False and the gap to the best proven lower bound. For
            "bounded" it limits the bound's iterations (the heuristic runs to its end); with
            "auto" it applies to the "bounded" instances only ("exact" runs to its proof).
        rel_gap: "bounded" stops improving its bound once ``gap <= rel_gap max(1, |objective|)``.
        exact_max_agents: the "auto" threshold (an int >= 0).
        start: [B, N] long, a previous assignment "bounded" improves instead of starting from
            its greedy insertion (entries < 0: agents to place; a row with none >= 0 starts
            cold); the other methods ignore it. None: cold starts.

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
        ``time_limit``, ``rel_gap`` or ``exact_max_agents``, or active agents with no consumer
        (M = 0).
    """
    so, de, d, act = check_inputs(supply, demand, dist, active, method, time_limit)
    if isinstance(rel_gap, bool) or not isinstance(rel_gap, (int, float)) or not rel_gap >= 0:
        raise ValueError(f"rel_gap must be a number >= 0, got {rel_gap!r}")
    if isinstance(exact_max_agents, bool) or not isinstance(exact_max_agents, int):
        raise TypeError(f"exact_max_agents must be an int >= 0, got {exact_max_agents!r}")
    if exact_max_agents < 0:
        raise ValueError(f"exact_max_agents must be an int >= 0, got {exact_max_agents!r}")
    st = _check_start(start, act.shape, de.shape[1])
    if method == "auto":
        big = act.sum(axis=1) > exact_max_agents
        if not big.any():
            method, time_limit = "exact", None
        elif big.all():
            method = "bounded"
    if method == "auto":  # a mixed batch: each part to its solver
        out = [np.empty((so.shape[0], so.shape[1]), np.int64), np.empty(so.shape[0])]
        out += [np.empty(so.shape[0], bool), np.empty(so.shape[0])]
        for part, sub in ((~big, "exact"), (big, "bounded")):
            tl = time_limit if sub == "bounded" else None
            sp = None if st is None else st[part]
            res = _dispatch(so[part], de[part], d[part], act[part], sub, tl, rel_gap, sp)
            for x, y in zip(out, res, strict=True):
                x[part] = y
        assign, obj, optimal, gap = out
    else:
        assign, obj, optimal, gap = _dispatch(so, de, d, act, method, time_limit, rel_gap, st)
    out = [torch.from_numpy(x) for x in (assign, obj, optimal, gap)]
    if not supply.is_cpu:
        out = [x.to(supply.device) for x in out]
    return AssignResult(*out)


def _check_start(start: torch.Tensor | None, shape: tuple, m: int) -> np.ndarray | None:
    """``start`` as an int64 numpy array [B, N] (entries in ``[-1, M)``), or None."""
    if start is None:
        return None
    if not isinstance(start, torch.Tensor) or start.dtype != torch.long:
        raise TypeError(f"start must be a long tensor or None, got {start!r:.60}")
    if tuple(start.shape) != tuple(shape):
        raise ValueError(f"start must have shape [B, N] = {tuple(shape)}, got {tuple(start.shape)}")
    st = start.detach().cpu().numpy()
    if ((st < -1) | (st >= m)).any():
        raise ValueError(f"start entries must be consumer indices in [-1, {m})")
    return st


def _dispatch(so, de, d, act, method: str, time_limit, rel_gap: float, start=None) -> tuple:
    """``(assignment, objective, optimal, gap)`` numpy arrays of one method on a batch."""
    if method == "exact":
        from .exact import solve_exact

        assign, obj, optimal, gap, _ = solve_exact(so, de, d, act, time_limit)
    elif method == "bounded":
        from .bounded import solve_bounded

        tl = np.inf if time_limit is None else float(time_limit)
        assign, obj, optimal, gap = solve_bounded(so, de, d, act, tl, rel_gap, start)
    else:
        from lgtc.validation import require_extra

        require_extra(
            "pyscipopt", "scip", "method='scip' (the reference solver; 'exact' is the default)"
        )
        from .scip import solve_scip

        assign, proven, lower = solve_scip(so, de, d, act, time_limit)
        obj = batch_objective(so, de, d, assign)
        optimal, gap = finish(obj, proven, lower)
    return assign, obj, optimal, gap
