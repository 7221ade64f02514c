"""Fast exact solver of Eq. QP (docs/semantics.md §3): batched, branch and bound compiled with
numba.

The search lives in ``_solve`` (reduction, decomposition, phases), ``_prepare`` (costs,
components, order), ``_bnb`` (branch and bound), ``_bounds`` (lower bounds) and ``_kernels``
(marginal costs, local search); this module adapts the arrays. The kernels are compiled on
first use and cached on disk (``cache=True``, kept consistent by ``_cache``): the first call
in a fresh checkout compiles for about 15-30 s (2 cores), later processes load them in about
half a second.
"""

from __future__ import annotations

import numpy as np

from ._solve import solve_one

# supergradient steps at the root and at other nodes, their step sizes, and the number of
# remaining agents at or below which the Lagrangian bound is skipped (see _bnb)
DEFAULT_PARAMS = np.array([40.0, 4.0, 0.5, 0.25, 4.0])


def solve_exact(
    so: np.ndarray,
    de: np.ndarray,
    dist: np.ndarray,
    active: np.ndarray,
    time_limit: float | None = None,
    params: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Solve Eq. QP exactly for each instance of a batch.

    Args:
        so: [B, N, K] float64 supplies; de: [B, M, K] demands; dist: [B, N, M] distances.
        active: [B, N] bool.
        time_limit: seconds per instance, or None for no limit.
        params: search parameters (``DEFAULT_PARAMS``).

    Returns:
        ``(assignment [B, N] int64, objective [B], optimal [B] bool, gap [B], nodes [B])``;
        ``objective - gap`` is a valid lower bound on each instance's optimum.
    """
    tl = np.inf if time_limit is None else float(time_limit)
    prm = DEFAULT_PARAMS if params is None else np.asarray(params, dtype=np.float64)
    so = np.ascontiguousarray(so, dtype=np.float64)
    de = np.ascontiguousarray(de, dtype=np.float64)
    dist = np.ascontiguousarray(dist, dtype=np.float64)
    active = np.ascontiguousarray(active, dtype=np.bool_)
    b, n = active.shape
    assign = np.empty((b, n), dtype=np.int64)
    obj, gap = np.empty(b), np.empty(b)
    optimal = np.empty(b, dtype=bool)
    nodes = np.empty(b, dtype=np.int64)
    # a Python loop: a compiled one would add the whole solver to one more compilation
    for t in range(b):
        assign[t], obj[t], optimal[t], gap[t], nodes[t] = solve_one(
            so[t], de[t], dist[t], active[t], tl, prm
        )
    return assign, obj, optimal, gap, nodes
