"""Lower bound of Eq. QP from its convex relaxation, by Frank-Wolfe (numba).

The relaxation lets each active agent's row ``x_i`` [M] range over the simplex (instead of a
vertex) and drops the column constraint ("each consumer gets an agent"); both only enlarge the
feasible set, so its minimum is <= the optimum of Eq. QP (docs/semantics.md §3). With
``S = x^T so`` [M, K] and ``r = de - S`` its objective is convex:

    f(x) = sum_{m,l} r_ml^2 + sum_im c_im x_im,   grad_im = c_im - 2 r_m . so_i.

For any feasible ``x``, convexity gives the Frank-Wolfe (duality-gap) bound
``f* >= f(x) + sum_i min_m grad_im - <grad, x>``; each iteration moves ``x`` to the vertex of
least linear cost with the exact line search of the quadratic, and the best bound seen is kept.
Each iteration costs O(N M K).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._kernels import _now

INF = np.inf


@nb.njit(cache=True)
def fw_bound(so, de, c, a0, max_iter: int, deadline: float, target: float):
    """Best Frank-Wolfe lower bound of the relaxation, from the vertex ``a0``.

    ``so`` [n, K], ``de`` [M, K], ``c`` [n, M] (Eq. QP's ``c_im``), ``a0`` [n] a start
    assignment. Stops after ``max_iter`` iterations, at ``deadline`` (``_now`` seconds) or once
    the bound reaches ``target``. Returns ``(bound, iterations)``.
    """
    n, k = so.shape
    m_ = de.shape[0]
    x = np.zeros((n, m_))
    S = np.zeros((m_, k))
    cx = 0.0
    for i in range(n):
        x[i, a0[i]] = 1.0
        cx += c[i, a0[i]]
        for kd in range(k):
            S[a0[i], kd] += so[i, kd]
    r = np.empty((m_, k))
    T = np.empty((m_, k))
    j = np.empty(n, np.int64)
    best = -INF
    it = 0
    while it < max_iter:
        it += 1
        f = cx
        for m in range(m_):
            for kd in range(k):
                r[m, kd] = de[m, kd] - S[m, kd]
                f += r[m, kd] ** 2
        gx, gmin, cs = 0.0, 0.0, 0.0
        for i in range(n):
            bi, bm = INF, 0
            for m in range(m_):
                g = c[i, m]
                for kd in range(k):
                    if so[i, kd] != 0.0:
                        g -= 2.0 * r[m, kd] * so[i, kd]
                gx += g * x[i, m]
                if g < bi:
                    bi, bm = g, m
            gmin += bi
            j[i] = bm
            cs += c[i, bm]
        lb = f + gmin - gx
        if lb > best:
            best = lb
        slope = gmin - gx  # <grad, s - x> <= 0
        if best >= target or slope >= 0.0 or _now() > deadline:
            break
        T[:] = 0.0
        for i in range(n):
            for kd in range(k):
                T[j[i], kd] += so[i, kd]
        curv = 0.0
        for m in range(m_):
            for kd in range(k):
                curv += (T[m, kd] - S[m, kd]) ** 2
        gam = 1.0 if curv <= 0.0 else min(1.0, -slope / (2.0 * curv))
        for i in range(n):
            for m in range(m_):
                x[i, m] *= 1.0 - gam
            x[i, j[i]] += gam
        for m in range(m_):
            for kd in range(k):
                S[m, kd] += gam * (T[m, kd] - S[m, kd])
        cx += gam * (cs - cx)
    return best, it
