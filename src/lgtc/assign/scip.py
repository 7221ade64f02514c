"""Reference solver of Eq. QP (docs/semantics.md §3): the MIQP, built with PySCIPOpt and solved by
SCIP.

Binaries ``a_im`` (active agents ``i``, consumers ``m``); ``sum_m a_im = 1``; ``sum_i a_im >= 1``
when there are at least M active agents. Two exact formulations of the objective ``l1 + l2``:

- ``"residual"``: residuals ``r_ml = de_ml - sum_i a_im so_il`` (free continuous variables and
  linear equalities, for the kinds ``l`` some active agent carries), epigraphs
  ``t_ml >= r_ml^2`` (convex quadratic constraints), minimize
  ``sum t_ml + sum c_im a_im + sum_{m, l not carried} de_ml^2``;
- ``"expand"``: ``l1`` expanded over binaries (``a_im^2 = a_im``):
  ``sum de^2 + sum_im a_im (|so_i|^2 - 2 de_m . so_i) + sum_m sum_{i<j} 2 so_i . so_j a_im a_jm``,
  the products in one epigraph constraint (SCIP linearizes products of binaries).

``"auto"`` takes ``"expand"`` where it was measured faster: at most 40 products, or at most 12
active agents that carry one kind each; ``"residual"`` otherwise (more robust on dense cases).
SCIP is run to a zero gap with tight tolerances and fast presolve/separation/heuristics settings; the returned objective is always recomputed
from the assignment (``problem.batch_objective``).
"""

from __future__ import annotations

import numpy as np
from pyscipopt import SCIP_PARAMSETTING, Model, quicksum
from scipy.optimize import linear_sum_assignment

from .problem import agent_costs, objective


def _fallback(c: np.ndarray, cover: bool) -> np.ndarray:
    """A feasible assignment of ``c`` [n, M] (used only if SCIP found none in its time)."""
    a = c.argmin(axis=1)
    if cover:
        rows, cols = linear_sum_assignment(c)  # one distinct agent per consumer
        a[rows] = cols
    return a


FORMULATIONS = ("auto", "residual", "expand")
EXPAND_MAX_AGENTS = 12
EXPAND_MAX_PRODUCTS = 40


def solve_scip_one(
    so: np.ndarray,
    de: np.ndarray,
    dist: np.ndarray,
    act: np.ndarray,
    time_limit: float | None,
    formulation: str = "auto",
) -> tuple[np.ndarray, bool, float]:
    """Solve Eq. QP for one instance with SCIP.

    ``so`` [N, K], ``de`` [M, K], ``dist`` [N, M], ``act`` [N] bool; ``formulation`` in
    ``FORMULATIONS``. Returns ``(assignment [N] int64 (-1 inactive), proven optimal, lower
    bound)``.
    """
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation={formulation!r}: accepted values are {FORMULATIONS}")
    n_all = so.shape[0]
    m_ = de.shape[0]
    out = -np.ones(n_all, dtype=np.int64)
    idx = np.flatnonzero(act)
    if idx.size == 0:
        return out, True, float((de**2).sum())
    s, d = so[idx], dist[idx]
    c = agent_costs(s, de, d)
    n = idx.size
    cover = n >= m_
    carried = np.flatnonzero((s > 0).any(axis=0))
    const = float((de[:, np.setdiff1d(np.arange(de.shape[1]), carried)] ** 2).sum())

    model = Model("eq_qp")
    model.hideOutput()
    model.setParam("limits/gap", 0.0)
    model.setParam("limits/absgap", 0.0)
    model.setParam("numerics/feastol", 1e-9)
    model.setParam("numerics/dualfeastol", 1e-9)
    # "fast" presolving, separation and heuristics: measured 2-5x faster here than the default
    # emphasis, with the same proven optima (they change the effort, not the stopping rule)
    model.setPresolve(SCIP_PARAMSETTING.FAST)
    model.setSeparating(SCIP_PARAMSETTING.FAST)
    model.setHeuristics(SCIP_PARAMSETTING.FAST)
    if time_limit is not None:
        model.setParam("limits/time", float(time_limit))
    a = {(i, m): model.addVar(vtype="B", name=f"a_{i}_{m}") for i in range(n) for m in range(m_)}
    for i in range(n):
        model.addCons(quicksum(a[i, m] for m in range(m_)) == 1)
    if cover:
        for m in range(m_):
            model.addCons(quicksum(a[i, m] for i in range(n)) >= 1)
    if formulation == "auto":
        share = (s > 0).astype(float) @ (s > 0).T.astype(float) > 0
        n_prod = m_ * int(share.sum() - np.trace(share)) // 2
        single = bool(((s > 0).sum(axis=1) <= 1).all())
        small = n_prod <= EXPAND_MAX_PRODUCTS or (n <= EXPAND_MAX_AGENTS and single)
        formulation = "expand" if small else "residual"
    obj = []
    if formulation == "residual":
        for m in range(m_):
            for kd in carried:
                r = model.addVar(lb=None, ub=None, name=f"r_{m}_{kd}")
                t = model.addVar(lb=0.0, ub=None, name=f"t_{m}_{kd}")
                terms = quicksum(float(s[i, kd]) * a[i, m] for i in range(n) if s[i, kd] > 0)
                model.addCons(r + terms == float(de[m, kd]))
                model.addCons(r * r <= t)
                obj.append(t)
    else:
        gram = s @ s.T
        lin = c - 2.0 * s @ de.T + np.diag(gram)[:, None]
        c = lin
        const = float((de**2).sum())
        prods = [
            2.0 * float(gram[i, j]) * a[i, m] * a[j, m]
            for m in range(m_)
            for i in range(n)
            for j in range(i + 1, n)
            if gram[i, j] > 0
        ]
        if prods:
            t = model.addVar(lb=None, ub=None, name="t")
            model.addCons(quicksum(prods) <= t)
            obj.append(t)
    obj.extend(float(c[i, m]) * a[i, m] for i in range(n) for m in range(m_) if c[i, m] != 0)
    model.setObjective(quicksum(obj) + const, "minimize")
    model.optimize()

    proven = model.getStatus() == "optimal"
    if model.getNSols() > 0:
        sol = model.getBestSol()
        x = np.array([[model.getSolVal(sol, a[i, m]) for m in range(m_)] for i in range(n)])
        local = x.argmax(axis=1)
    else:
        local = _fallback(agent_costs(s, de, d), cover)
        proven = False
    out[idx] = local
    lower = float(model.getDualbound())
    if proven:
        lower = objective(so, de, dist, out)
    return out, proven, lower


def solve_scip(
    so: np.ndarray,
    de: np.ndarray,
    dist: np.ndarray,
    active: np.ndarray,
    time_limit: float | None = None,
    formulation: str = "auto",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``solve_scip_one`` over a batch (``so`` [B, N, K], ``de`` [B, M, K], ``dist`` [B, N, M],
    ``active`` [B, N]); ``time_limit`` is per instance. Returns assignment, proven, lower."""
    b = so.shape[0]
    assign = -np.ones(active.shape, dtype=np.int64)
    proven = np.zeros(b, dtype=bool)
    lower = np.zeros(b)
    for t in range(b):
        assign[t], proven[t], lower[t] = solve_scip_one(
            so[t], de[t], dist[t], active[t], time_limit, formulation
        )
    return assign, proven, lower
