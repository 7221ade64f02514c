"""Time-bounded solver of Eq. QP for large teams (docs/semantics.md §3): a heuristic assignment
and a proven lower bound, so the result states its optimality gap.

Per instance: greedy insertion in decreasing ``|so_i|^2`` then local search (coverage repair,
moves, swaps; ``_kernels``) give a feasible assignment; the Frank-Wolfe bound of the convex
relaxation (``_relax``) gives ``lower <= optimum``. ``gap = objective - lower``; the bound
iterations stop at the time limit or once ``gap <= rel_gap |objective|``. The answer is proven
optimal only when the gap closes (``problem.finish``), which on large instances it rarely does:
the relaxation splits agents fractionally, so a gap of a few percent is typical (measured in
``benchmarks/scale.py``).
"""

from __future__ import annotations

import numpy as np

from ._kernels import _now, greedy, local_search
from ._pruned import local_search_pruned
from ._relax import fw_bound
from .problem import agent_costs, finish

#: Frank-Wolfe iterations at most (the time limit usually stops it first on large instances).
MAX_ITER = 2000
#: Rounds of moves and swaps of a warm-started local search (a mid-episode event changes a
#: few demands: the previous assignment is nearly locally optimal; measured in
#: ``benchmarks/scale.py``, the env step at N = 1000 was dominated by running it to the end).
WARM_ROUNDS = 1
#: The heuristic's local search: ``_pruned.local_search_pruned`` (True), or the unpruned
#: ``_kernels.local_search`` (False), the reference that the pruned one equals bit for bit
#: (tests/assign/test_assign_pruned.py compares them, in the env too); measured in
#: docs/experiments/scale.md ("The pruned local search").
PRUNED_SEARCH = True


def heuristic_assignment(
    so: np.ndarray,
    de: np.ndarray,
    c: np.ndarray,
    start: np.ndarray | None = None,
    max_rounds: int = -1,
) -> np.ndarray:
    """A feasible assignment [n] of ``n`` (active) agents: greedy (or ``start``) then local
    search.

    The column constraint is enforced when ``n >= M``. ``so`` [n, K], ``de`` [M, K], ``c``
    [n, M] (``problem.agent_costs``); ``start`` [n] a previous assignment to improve (entries
    < 0: agents to place, each at its cheapest consumer), None to start from the greedy
    insertion; ``max_rounds``: rounds of the local search (-1: to a local optimum).
    """
    n = so.shape[0]
    sq = (so**2).sum(axis=1)
    order = np.argsort(-sq, kind="stable")
    s = np.ascontiguousarray(so[order])
    cs = np.ascontiguousarray(c[order])
    q = np.ascontiguousarray(sq[order])
    if start is None:
        a = greedy(s, q, cs, de)
    else:
        a = np.ascontiguousarray(start[order], dtype=np.int64)
        new = a < 0
        a[new] = cs[new].argmin(axis=1)
    tol = 1e-10 * max(1.0, float((de**2).sum()))
    search = local_search_pruned if PRUNED_SEARCH else local_search
    search(a, s, q, cs, de, n >= de.shape[0], 0, tol, max_rounds)
    out = np.empty(n, dtype=np.int64)
    out[order] = a
    return out


def solve_bounded_one(
    so: np.ndarray,
    de: np.ndarray,
    dist: np.ndarray,
    act: np.ndarray,
    time_limit: float,
    rel_gap: float,
    start: np.ndarray | None = None,
) -> tuple[np.ndarray, float, float]:
    """One instance: ``(assignment [N] (-1 inactive), objective, lower bound)``; ``start``
    [N] a previous assignment to warm-start from (``WARM_ROUNDS`` of local search) or None."""
    t0 = _now()
    out = -np.ones(so.shape[0], dtype=np.int64)
    idx = np.flatnonzero(act)
    if idx.size == 0:
        v = float((de**2).sum())
        return out, v, v
    s = np.ascontiguousarray(so[idx])
    c = np.ascontiguousarray(agent_costs(s, de, dist[idx]))
    warm = None if start is None or not (start[idx] >= 0).any() else start[idx]
    a = heuristic_assignment(s, de, c, warm, -1 if warm is None else WARM_ROUNDS)
    out[idx] = a
    delivered = np.zeros_like(de)
    np.add.at(delivered, a, s)
    v = float(((de - delivered) ** 2).sum() + c[np.arange(idx.size), a].sum())  # Eq. QP
    target = v - rel_gap * max(1.0, abs(v))
    lower, _ = fw_bound(s, de, c, a, MAX_ITER, t0 + time_limit, target)
    return out, v, min(float(lower), v)


def solve_bounded(
    so: np.ndarray,
    de: np.ndarray,
    dist: np.ndarray,
    active: np.ndarray,
    time_limit: float,
    rel_gap: float,
    start: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``solve_bounded_one`` over a batch (``so`` [B, N, K], ``de`` [B, M, K], ``dist``
    [B, N, M], ``active`` [B, N], ``start`` [B, N] or None); ``time_limit`` seconds per
    instance. An instance whose ``start`` row has no entry >= 0 starts cold.

    Returns ``(assignment [B, N], objective [B], optimal [B], gap [B])``.
    """
    b = so.shape[0]
    assign = -np.ones(active.shape, dtype=np.int64)
    obj, lower = np.zeros(b), np.zeros(b)
    for t in range(b):
        assign[t], obj[t], lower[t] = solve_bounded_one(
            so[t], de[t], dist[t], active[t], time_limit, rel_gap,
            None if start is None else start[t],
        )  # fmt: skip
    optimal, gap = finish(obj, np.zeros(b, dtype=bool), lower)
    return assign, obj, optimal, gap
