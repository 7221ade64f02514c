"""Numba kernels of the env's per-step geometry on the CPU (docs/design.md, "Swarm scale"), each
giving the torch
rule it replaces bit for bit (``tests/env/test_graph_kernel.py``):

- ``pair_dist``: ``graph.pairwise_dist`` with the arithmetic of torch's CPU vector norm of
  the differences (see its doc);
- ``nearest_k``: ``graph.adjacency``'s k-nearest rule. One pass over each row of the
  distances keeps the ``k`` nearest admissible columns seen so far in a buffer sorted by
  ``(distance, column)``; columns come in increasing order, so an equal distance never
  displaces an earlier column: the buffer ends as the first ``k`` of a stable sort of the
  row's admissible distances, the dense rule's ``k`` nearest with ties at the ``k``-th
  distance to the lower index;
- ``close_pairs``: ``rewards.ClosePairs.of``'s lists;
- ``nearest_inside``: ``delivery.consumer_index``;
- ``grid_nearest_k`` and ``grid_close_pairs``: ``nearest_k`` and ``close_pairs`` of
  ``pair_dist(pos, pos)`` without the ``[B, N, N]`` distances, on a uniform grid of cells
  (``graph.GRID_MIN_AGENTS``; ``tests/env/test_grid.py``).

Self-contained (no callee in another file), so numba's on-disk cache (``cache=True``) follows
this file's source.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.extending import intrinsic


@intrinsic
def _fma(typingctx, x, y, z):
    """``x y + z`` rounded once (LLVM's ``llvm.fma``), in the type of ``x``."""
    sig = x(x, y, z)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@nb.njit(cache=True)
def pair_dist(a, b, out) -> None:
    """``out[t, p, q] = |a[t, p] - b[t, q]|`` for ``a`` ``[B, P, n]``, ``b`` ``[B, Q, n]``
    (one float dtype): per coordinate the difference, then ``acc = fma(x, x, acc)`` from
    ``acc = 0`` in coordinate order, then the square root, in that dtype. That is how torch's
    CPU ``norm(dim=-1)`` of the differences reduces 2 or 3 coordinates on FMA hardware
    (measured bit for bit; ``graph.pairwise_dist`` checks it before use)."""
    B, P, n = a.shape
    Q = b.shape[1]
    for t in range(B):
        for p in range(P):
            for q in range(Q):
                acc = a.dtype.type(0.0)
                for e in range(n):
                    x = a[t, p, e] - b[t, q, e]
                    acc = _fma(x, x, acc)
                out[t, p, q] = np.sqrt(acc)


@nb.njit(cache=True)
def _insert(bd, bj, t: int, x, j: int) -> None:
    """Put ``(x, j)`` into the buffer ``bd`` (distances) / ``bj`` (columns), sorted by
    ``(distance, column)`` over its first ``t`` slots, at slot ``t`` or below: the larger
    entries shift up one slot (the one at ``t``, if any, is dropped)."""
    while t > 0 and (bd[t - 1] > x or (bd[t - 1] == x and bj[t - 1] > j)):
        bd[t] = bd[t - 1]
        bj[t] = bj[t - 1]
        t -= 1
    bd[t] = x
    bj[t] = j


@nb.njit(cache=True)
def nearest_k(d, radius: float, active, k: int, out) -> None:
    """``out[b, i, j] = 1`` for the ``k`` nearest ``j`` of each active ``i`` among the active
    ``j != i`` with ``d[b, i, j] <= radius`` (ties to the lower ``j``); ``d`` ``[B, N, N]``,
    ``active`` ``[B, N]`` bool, ``out`` ``[B, N, N]`` zeros on entry, ``k >= 1`` (the caller's
    check: the buffer has ``k`` slots); ``radius`` of ``d``'s dtype (as torch compares
    ``d <= radius``). A NaN distance is not admissible (``d <= radius`` is then False)."""
    B, N = active.shape
    bd = np.empty(k, d.dtype)  # the buffer: distances, ascending...
    bj = np.empty(k, np.int64)  # ...and their columns
    for b in range(B):
        for i in range(N):
            if not active[b, i]:
                continue
            n = 0
            lim = radius  # admits x <= lim while the buffer fills, then x < lim (its last)
            for j in range(N):
                x = d[b, i, j]
                if not x <= lim or (n == k and x == lim) or j == i or not active[b, j]:
                    continue
                # the slot freed (the last one when full); the columns come in increasing
                # order, so an equal distance never moves an earlier column (stable)
                _insert(bd, bj, n if n < k else k - 1, x, j)
                if n < k:
                    n += 1
                if n == k:
                    lim = bd[k - 1]
            for t in range(n):
                out[b, i, bj[t]] = 1.0


@nb.njit(cache=True)
def close_pairs(d, eps: float, active):
    """``(b, i, j, dist)``: the ordered pairs of active agents ``i != j`` with
    ``d[b, i, j] < eps``, in row-major order (as ``nonzero`` lists them); ``d`` ``[B, N, N]``,
    ``active`` ``[B, N]`` bool, ``eps`` of ``d``'s dtype (``rewards.ClosePairs.of``)."""
    B, N = active.shape
    n = 0  # an upper bound (self and inactive pairs included): a branch-free count
    for b in range(B):
        for i in range(N):
            for j in range(N):
                n += d[b, i, j] < eps
    ob = np.empty(n, np.int64)
    oi = np.empty(n, np.int64)
    oj = np.empty(n, np.int64)
    od = np.empty(n, d.dtype)
    t = 0
    W = 16  # columns tested at once (branch-free) before those of a block are looked at
    for b in range(B):
        for i in range(N):
            if not active[b, i]:
                continue
            for j0 in range(0, N, W):
                j1 = min(j0 + W, N)
                hit = False
                for j in range(j0, j1):
                    hit |= d[b, i, j] < eps
                if not hit:
                    continue
                for j in range(j0, j1):
                    x = d[b, i, j]
                    if x < eps and j != i and active[b, j]:
                        ob[t], oi[t], oj[t], od[t] = b, i, j, x
                        t += 1
    return ob[:t], oi[:t], oj[:t], od[:t]


@nb.njit(cache=True)
def nearest_inside(dist, radius, active, out) -> None:
    """``out[b, i]``: the consumer agent ``i`` is at (``delivery.consumer_index``), -1 for
    none: the first ``m`` of least ``dist[b, i, m]`` counting those outside ``radius[b, m]``
    as infinitely far (torch's ``argmin`` of the masked row: its first minimum), kept if
    inside and the agent is active. ``dist`` ``[B, N, M]`` (M >= 1), ``radius`` ``[B, M]`` of
    its dtype, ``active`` ``[B, N]`` bool, ``out`` ``[B, N]`` int64."""
    B, N, M = dist.shape
    inf = dist.dtype.type(np.inf)
    for b in range(B):
        for i in range(N):
            best, bm, ins = inf, 0, False
            for m in range(M):
                x = dist[b, i, m]
                inside = x <= radius[b, m]
                v = x if inside else inf
                if m == 0 or v < best:
                    best, bm, ins = v, m, inside
            out[b, i] = bm if ins and active[b, i] else -1


# ----- the uniform grid of cells (design.md "Swarm scale"): the capped graph and the close
# pairs without the
# [B, N, N] distances. Per candidate pair the distance is ``pair_dist``'s (the same operations
# in the same order), so every comparison sees the dense rule's value.

#: the relative margin of the grid's stopping bounds over a computed distance: a rounded
#: distance differs from the exact one by a few ulp, far below it (searching further is safe)
_MARGIN = 1e-5


@nb.njit(cache=True)
def _grid(pos, b: int, mask, per_cell: float, h_min: float):
    """The cells of the agents ``i`` of env ``b`` with ``mask[b, i]`` and finite coordinates
    (``pos`` ``[B, N, 2]``): ``(x0, y0, h, gx, gy, start [gx gy + 1], order, cell [N])``. Cell
    ``(cx, cy)`` is ``[x0 + cx h, x0 + (cx + 1) h) x [y0 + cy h, ...)``, index ``cx gy + cy``;
    ``order[start[c]:start[c + 1]]`` its agents in index order; ``cell[i] = -1`` for the agents
    left out. ``h``: about ``per_cell`` agents a cell, at least ``h_min``, at most 1024 cells a
    side. The bounding box is computed in float64, where the positions are exact."""
    N = pos.shape[1]
    x0, y0, x1, y1, n = np.inf, np.inf, -np.inf, -np.inf, 0
    for i in range(N):
        x, y = np.float64(pos[b, i, 0]), np.float64(pos[b, i, 1])
        if mask[b, i] and np.isfinite(x) and np.isfinite(y):
            x0, y0, x1, y1, n = min(x0, x), min(y0, y), max(x1, x), max(y1, y), n + 1
    cell = np.full(N, -1, np.int64)
    if n == 0:
        return 0.0, 0.0, 1.0, 1, 1, np.zeros(2, np.int64), np.empty(0, np.int64), cell
    ex, ey = x1 - x0, y1 - y0
    w = max(ex, ey)
    h = max(np.sqrt(per_cell * max(ex * ey, w * w / n) / n), h_min, w / 1024.0)
    if not h > 0.0:  # every agent on one point
        h = 1.0
    gx, gy = int(ex / h) + 1, int(ey / h) + 1
    count = np.zeros(gx * gy + 1, np.int64)
    for i in range(N):
        x, y = np.float64(pos[b, i, 0]), np.float64(pos[b, i, 1])
        if mask[b, i] and np.isfinite(x) and np.isfinite(y):
            cx = min(max(int(np.floor((x - x0) / h)), 0), gx - 1)
            cy = min(max(int(np.floor((y - y0) / h)), 0), gy - 1)
            cell[i] = cx * gy + cy
            count[cell[i] + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(N):  # in index order: each cell's agents come sorted
        if cell[i] >= 0:
            order[fill[cell[i]]] = i
            fill[cell[i]] += 1
    return x0, y0, h, gx, gy, start, order, cell


@nb.njit(cache=True)
def _dist2(pos, b: int, i: int, j: int):
    """``pair_dist``'s ``|pos[b, i] - pos[b, j]|`` of 2 coordinates, in ``pos``'s dtype."""
    acc = pos.dtype.type(0.0)
    for e in range(2):
        x = pos[b, i, e] - pos[b, j, e]
        acc = _fma(x, x, acc)
    return np.sqrt(acc)


@nb.njit(cache=True)
def _ring_gap(px: float, py: float, g, cx: int, cy: int, r: int) -> float:
    """The distance from ``(px, py)`` to the nearest cell outside the ``(2r + 1)^2`` block
    around cell ``(cx, cy)`` of the grid ``g = (x0, y0, h, gx, gy)`` (float64; ``inf``: no
    cell is left outside), less a tolerance for the cells' rounding."""
    x0, y0, h, gx, gy = g
    gap = np.inf
    if cx - r > 0:
        gap = min(gap, px - (x0 + (cx - r) * h))
    if cx + r < gx - 1:
        gap = min(gap, x0 + (cx + r + 1) * h - px)
    if cy - r > 0:
        gap = min(gap, py - (y0 + (cy - r) * h))
    if cy + r < gy - 1:
        gap = min(gap, y0 + (cy + r + 1) * h - py)
    return gap - 1e-9 * (1.0 + abs(x0) + abs(y0) + gx * h + gy * h)


@nb.njit(cache=True)
def grid_nearest_k(pos, radius: float, active, k: int, normalize: bool, out) -> None:
    """``nearest_k`` of the distances ``pair_dist(pos, pos)`` without forming them, on a
    uniform grid of cells (``_grid``): ``out[b, i, j] = 1`` (``normalize``: ``1 / deg_i``, the
    division in ``pos``'s dtype as ``graph.left_normalize`` does it) for the ``k`` smallest
    ``(distance, j)`` of each active ``i`` over the active ``j != i`` with distance
    ``<= radius`` (ties to the lower ``j``; ``_k_nearest``). ``pos`` ``[B, N, 2]``, ``active``
    ``[B, N]`` bool, ``radius`` finite of ``pos``'s dtype, ``k >= 1``, ``out`` ``[B, N, N]``
    zeros on entry. An agent with a non-finite coordinate has no neighbour and is none (the
    dense rule: its distances are NaN or above a finite radius)."""
    B, N = active.shape
    one = pos.dtype.type(1.0)
    bd = np.empty(k, pos.dtype)  # the buffer: distances, ascending by (distance, column)...
    bj = np.empty(k, np.int64)  # ...and their columns
    for b in range(B):
        x0, y0, h, gx, gy, start, order, cell = _grid(pos, b, active, 2.0, 0.0)
        g = (x0, y0, h, gx, gy)
        for i in range(N):
            if cell[i] < 0:
                continue
            n = _k_nearest(pos, b, i, radius, k, g, start, order, cell, bd, bj)
            v = one / pos.dtype.type(max(n, 1)) if normalize else one  # (clamp_min(1))
            for t in range(n):
                out[b, i, bj[t]] = v


@nb.njit(cache=True)
def grid_nearest_lists(pos, radius: float, active, k: int, idx, w, mask) -> None:
    """``grid_nearest_k``'s normalized support as neighbour lists ``idx``, ``w``, ``mask``
    ``[B, N, k]`` (``graph.Neighbors``): row ``i`` holds its neighbours in increasing ``j``
    with the weight ``1 / deg_i`` (the same division), then padding ``j = i``, weight 0, mask
    False; every entry is written."""
    B, N = active.shape
    one = pos.dtype.type(1.0)
    zero = pos.dtype.type(0.0)
    bd = np.empty(k, pos.dtype)
    bj = np.empty(k, np.int64)
    for b in range(B):
        x0, y0, h, gx, gy, start, order, cell = _grid(pos, b, active, 2.0, 0.0)
        g = (x0, y0, h, gx, gy)
        for i in range(N):
            n = 0
            if cell[i] >= 0:
                n = _k_nearest(pos, b, i, radius, k, g, start, order, cell, bd, bj)
            srt = np.sort(bj[:n])
            v = one / pos.dtype.type(max(n, 1))
            for t in range(k):
                real = t < n
                idx[b, i, t] = srt[t] if real else i
                w[b, i, t] = v if real else zero
                mask[b, i, t] = real


@nb.njit(cache=True)
def _k_nearest(pos, b: int, i: int, radius: float, k: int, g, start, order, cell, bd, bj) -> int:
    """The ``k`` smallest ``(distance, j)`` of agent ``i`` of env ``b`` (in the grid ``g``,
    ``start``, ``order``, ``cell`` of ``_grid``) over the agents of the grid ``j != i`` with
    distance ``<= radius``, into ``bd``, ``bj`` ascending; returns how many (at most ``k``).
    The rings of cells around ``i``'s cell are searched until the distance to every cell left
    is above the ``k``-th distance found (or the radius), by a margin (``_MARGIN``) over the
    distances' rounding."""
    gy = g[4]
    gx = g[3]
    cx, cy = cell[i] // gy, cell[i] % gy
    px, py = np.float64(pos[b, i, 0]), np.float64(pos[b, i, 1])
    n, r = 0, 0
    while True:
        for ix in range(max(cx - r, 0), min(cx + r, gx - 1) + 1):
            edge = ix == cx - r or ix == cx + r
            for iy in range(max(cy - r, 0), min(cy + r, gy - 1) + 1):
                if not (edge or iy == cy - r or iy == cy + r):
                    continue  # inside the block: an earlier ring
                c = ix * gy + iy
                for s in range(start[c], start[c + 1]):
                    j = order[s]
                    if j == i:
                        continue
                    x = _dist2(pos, b, i, j)
                    if n < k:
                        if not x <= radius:
                            continue
                    elif not (x < bd[k - 1] or (x == bd[k - 1] and j < bj[k - 1])):
                        continue
                    _insert(bd, bj, n if n < k else k - 1, x, j)  # (the last when full)
                    if n < k:
                        n += 1
        lim = np.float64(bd[k - 1]) if n == k else np.float64(radius)
        if _ring_gap(px, py, g, cx, cy, r) > lim * (1.0 + _MARGIN):
            break  # (an infinite gap: no cell left)
        r += 1
    return n


@nb.njit(cache=True)
def _grow(a, n: int):
    """``a`` with room for twice ``n`` entries, its first ``n`` kept."""
    out = np.empty(2 * n, a.dtype)
    out[:n] = a[:n]
    return out


@nb.njit(cache=True)
def grid_close_pairs(pos, eps: float, active):
    """``close_pairs`` of the distances ``pair_dist(pos, pos)`` without forming them, on a
    uniform grid of cells at least ``eps`` wide: ``(b, i, j, dist)`` of the ordered pairs of
    active agents ``i != j`` closer than ``eps``, in row-major order (``b``, then ``i``, then
    ``j`` ascending). ``pos`` ``[B, N, 2]``, ``active`` ``[B, N]`` bool, ``eps`` finite of
    ``pos``'s dtype. Each agent looks at the cells that meet the box ``eps`` around it, widened
    by a margin (``_MARGIN``, and an absolute one) over the distances' and the cells' rounding:
    the float64 subtraction and division that place a point in its cell are monotonic, so a
    point closer than the widened half-width lies in a cell of that range."""
    B, N = active.shape
    cap = 64
    ob, oi = np.empty(cap, np.int64), np.empty(cap, np.int64)
    oj, od = np.empty(cap, np.int64), np.empty(cap, pos.dtype)
    cj, cd = np.empty(N, np.int64), np.empty(N, pos.dtype)  # one row's pairs, by column
    e = np.float64(eps) * (1.0 + _MARGIN)
    t = 0
    for b in range(B):
        x0, y0, h, gx, gy, start, order, cell = _grid(pos, b, active, 2.0, max(e, 0.0))
        for i in range(N):
            if cell[i] < 0:
                continue
            px, py = np.float64(pos[b, i, 0]), np.float64(pos[b, i, 1])
            f = e + 1e-9 * (1.0 + abs(px) + abs(py))  # (the margin over the cells' rounding)
            lx = min(max(int(np.floor((px - f - x0) / h)), 0), gx - 1)
            hx = min(max(int(np.floor((px + f - x0) / h)), 0), gx - 1)
            ly = min(max(int(np.floor((py - f - y0) / h)), 0), gy - 1)
            hy = min(max(int(np.floor((py + f - y0) / h)), 0), gy - 1)
            m = 0
            for ix in range(lx, hx + 1):
                for iy in range(ly, hy + 1):
                    c = ix * gy + iy
                    for s in range(start[c], start[c + 1]):
                        j = order[s]
                        x = _dist2(pos, b, i, j)
                        if j == i or not x < eps:
                            continue
                        u = m
                        while u > 0 and cj[u - 1] > j:  # sorted by column
                            cj[u], cd[u] = cj[u - 1], cd[u - 1]
                            u -= 1
                        cj[u], cd[u] = j, x
                        m += 1
            for u in range(m):
                if t == ob.shape[0]:
                    ob, oi, oj, od = _grow(ob, t), _grow(oi, t), _grow(oj, t), _grow(od, t)
                ob[t], oi[t], oj[t], od[t] = b, i, cj[u], cd[u]
                t += 1
    return ob[:t], oi[:t], oj[:t], od[:t]
