"""Numba kernels of the exact Eq. QP solver: marginal costs, values, greedy, local search.

All kernels work on one sub-problem of ``n`` agents with positive supply, in "delta" space:
the value of a (partial) assignment is ``sum_m (|de_m - S_m|^2 - |de_m|^2) + sum_i c_{i,a_i}``
where ``S_m`` [K] is the supply delivered to consumer ``m``; adding ``sum_m |de_m|^2`` gives the
objective of Eq. QP. Shapes: ``so`` [n, K], ``sq`` [n] (``|so_i|^2``), ``c`` [n, M], ``de`` [M, K].

Marginal cost of adding agent ``j`` to consumer ``m`` given ``S``::

    u_jm(S) = c_jm - 2 (de_m - S_m) . so_j + |so_j|^2

It only grows as ``S`` grows (supplies are >= 0); ``_bounds`` builds lower bounds from it.
Also here: the water filling of the Lagrangian bound, a clock, and an input check.
"""

from __future__ import annotations

import numba as nb
import numpy as np

INF = np.inf


@nb.njit(cache=True)
def _marginal(j: int, m: int, so, sq, c, de, S) -> float:
    acc = 0.0
    for kd in range(so.shape[1]):
        if so[j, kd] != 0.0:
            acc += (de[m, kd] - S[m, kd]) * so[j, kd]
    return c[j, m] - 2.0 * acc + sq[j]


@nb.njit(cache=True)
def value_of(assign, so, c, de) -> float:
    """Delta-space value of a complete assignment ``assign`` [n] of the sub-problem."""
    n, k = so.shape
    m_ = de.shape[0]
    S = np.zeros((m_, k))
    v = 0.0
    for i in range(n):
        v += c[i, assign[i]]
        for kd in range(k):
            S[assign[i], kd] += so[i, kd]
    for m in range(m_):
        for kd in range(k):
            v += (de[m, kd] - S[m, kd]) ** 2 - de[m, kd] ** 2
    return v


@nb.njit(cache=True)
def greedy(so, sq, c, de):
    """Greedy insertion in the given agent order: each agent to its cheapest consumer."""
    n, k = so.shape
    m_ = de.shape[0]
    S = np.zeros((m_, k))
    a = np.empty(n, np.int64)
    for i in range(n):
        best, bm = INF, 0
        for m in range(m_):
            u = _marginal(i, m, so, sq, c, de, S)
            if u < best:
                best, bm = u, m
        a[i] = bm
        for kd in range(k):
            S[bm, kd] += so[i, kd]
    return a


@nb.njit(cache=True)
def local_search(a, so, sq, c, de, cover: bool, z: int, tol: float, max_rounds: int):
    """Make ``a`` [n] feasible and locally optimal, in place: coverage repair, moves, swaps.

    ``cover``: each consumer needs one agent; ``z`` zero-supply agents can fill uncovered ones
    (the caller guarantees ``n + z >= M`` when ``cover``). Every accepted move or swap lowers
    the value by more than ``tol``, so the loop terminates; ``max_rounds`` > 0 stops it after
    that many rounds of moves and swaps (feasibility is repaired first, so the result is
    feasible either way), -1 runs it to a local optimum.
    """
    S, cnt = _repair(a, so, sq, c, de, cover, z)
    improved = True
    rounds = 0
    while improved and rounds != max_rounds:
        rounds += 1
        improved = _move_round(a, so, sq, c, de, cover, z, tol, S, cnt)
        improved = _swap_round(a, so, c, de, tol, S) or improved


@nb.njit(cache=True)
def _repair(a, so, sq, c, de, cover: bool, z: int):
    """``local_search``'s start: the delivered supplies ``S`` [M, K] and counts ``cnt`` [M] of
    ``a``, after the coverage repair (``cover``: the cheapest agent from a shared consumer
    moved into each uncovered one, until at most ``z`` are left)."""
    n, k = so.shape
    m_ = de.shape[0]
    S = np.zeros((m_, k))
    cnt = np.zeros(m_, np.int64)
    for i in range(n):
        cnt[a[i]] += 1
        for kd in range(k):
            S[a[i], kd] += so[i, kd]
    if cover:  # repair: move the cheapest agent from a shared consumer into each uncovered one
        unc = 0
        for m in range(m_):
            unc += cnt[m] == 0
        for m in range(m_):
            if unc <= z:
                break
            if cnt[m] > 0:
                continue
            best, bi = INF, -1
            for i in range(n):
                f = a[i]
                if cnt[f] < 2:
                    continue
                for kd in range(k):
                    S[f, kd] -= so[i, kd]
                d = _marginal(i, m, so, sq, c, de, S) - _marginal(i, f, so, sq, c, de, S)
                for kd in range(k):
                    S[f, kd] += so[i, kd]
                if d < best:
                    best, bi = d, i
            f = a[bi]
            cnt[f] -= 1
            cnt[m] += 1
            a[bi] = m
            for kd in range(k):
                S[f, kd] -= so[bi, kd]
                S[m, kd] += so[bi, kd]
            unc -= 1
    return S, cnt


@nb.njit(cache=True)
def _move_round(a, so, sq, c, de, cover: bool, z: int, tol: float, S, cnt) -> bool:
    """One round of single moves of ``local_search`` (agents in index order, each to its best
    consumer if that lowers the value by more than ``tol``), in place; whether one moved."""
    n, k = so.shape
    m_ = de.shape[0]
    improved = False
    unc = 0
    for m in range(m_):
        unc += cnt[m] == 0
    for i in range(n):  # single moves
        f = a[i]
        for kd in range(k):
            S[f, kd] -= so[i, kd]
        out = _marginal(i, f, so, sq, c, de, S)
        best, bm = -tol, -1
        for m in range(m_):
            if m == f:
                continue
            if cover and cnt[f] == 1 and cnt[m] > 0 and unc + 1 > z:
                continue
            d = _marginal(i, m, so, sq, c, de, S) - out
            if d < best:
                best, bm = d, m
        if bm < 0:
            bm = f
        else:
            improved = True
            unc += (cnt[f] == 1) - (cnt[bm] == 0)
            cnt[f] -= 1
            cnt[bm] += 1
            a[i] = bm
        for kd in range(k):
            S[bm, kd] += so[i, kd]
    return improved


@nb.njit(cache=True)
def _swap_delta(i, j, f, g, so, c, de, S) -> float:
    """The value's change when agents ``i`` (at ``f``) and ``j`` (at ``g``) swap consumers."""
    d = c[j, f] + c[i, g] - c[i, f] - c[j, g]
    for kd in range(so.shape[1]):
        t = so[j, kd] - so[i, kd]
        if t != 0.0:
            rf = de[f, kd] - S[f, kd]
            rg = de[g, kd] - S[g, kd]
            d += (rf - t) ** 2 - rf**2 + (rg + t) ** 2 - rg**2
    return d


@nb.njit(cache=True)
def _swap(i, j, f, g, a, so, S) -> None:
    """Agents ``i`` (at ``f``) and ``j`` (at ``g``) swap consumers, in place."""
    a[i], a[j] = g, f
    for kd in range(so.shape[1]):
        t = so[j, kd] - so[i, kd]
        S[f, kd] += t
        S[g, kd] -= t


@nb.njit(cache=True)
def _swap_round(a, so, c, de, tol: float, S) -> bool:
    """One round of swaps of ``local_search`` (pairs ``i < j`` in order, each swapped if that
    lowers the value by more than ``tol``; counts unchanged, so coverage is kept), in place;
    whether one was made."""
    n = so.shape[0]
    improved = False
    for i in range(n):
        for j in range(i + 1, n):
            f, g = a[i], a[j]
            if f == g:
                continue
            if _swap_delta(i, j, f, g, so, c, de, S) < -tol:
                improved = True
                _swap(i, j, f, g, a, so, S)
    return improved


@nb.njit(cache=True)
def _now() -> float:
    with nb.objmode(t="float64"):
        t = _perf_counter()
    return t


def _perf_counter() -> float:
    import time

    return time.perf_counter()


@nb.njit(cache=True)
def water_fill(a, cap: float, x, srt) -> float:
    """``min sum_m x_m^2 - a_m x_m`` over ``x >= 0, sum_m x_m = cap``; ``x`` [M] gets the argmin.

    The solution is ``x_m = max(0, a_m / 2 - nu)`` with ``nu`` set by the sum (water filling).
    ``srt`` [M] is scratch space.
    """
    m_ = a.shape[0]
    if cap <= 0.0:
        for m in range(m_):
            x[m] = 0.0
        return 0.0
    for m in range(m_):  # insertion sort of a / 2, decreasing
        h = 0.5 * a[m]
        t = m
        while t > 0 and srt[t - 1] < h:
            srt[t] = srt[t - 1]
            t -= 1
        srt[t] = h
    acc = 0.0
    nu = 0.0
    for t in range(m_):
        acc += srt[t]
        nu = (acc - cap) / (t + 1)
        if t == m_ - 1 or srt[t + 1] <= nu:
            break
    v = 0.0
    for m in range(m_):
        xm = 0.5 * a[m] - nu
        if xm < 0.0:
            xm = 0.0
        x[m] = xm
        v += xm * xm - a[m] * xm
    return v


@nb.njit(cache=True)
def bad_value(a) -> int:
    """0 if every entry of the C-contiguous ``a`` is finite and >= 0, else 1 (NaN),
    2 (infinite) or 3 (negative), for the first offending entry."""
    for v in a.ravel():
        if v != v:
            return 1
        if v == np.inf or v == -np.inf:
            return 2
        if v < 0.0:
            return 3
    return 0
