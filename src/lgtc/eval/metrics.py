"""Pure metrics of the experiments: clustering agreement, simple clusterings, reallocation time.

Everything here works on plain sequences / numpy arrays and has no side effects:

- :func:`adjusted_rand_index`: agreement of two labelings, 1 for the same partition (up to
  relabeling), about 0 for independent ones (Hubert and Arabie's adjusted Rand index).
- :func:`cluster_1d_gaps`: ``k`` groups of scalar values, cut at the ``k - 1`` widest gaps.
- :func:`cluster_cosine`: ``k`` groups of vectors, average-linkage agglomeration on the
  cosine distance.
- :func:`normalized_projection`: the paper's "normalized projection on the unitary vector" of
  a state trajectory, ``<x / |x|, u>``.
- :func:`reallocation_time`: time from a drain until a coverage timeline is True again.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np


def _pairs(n: np.ndarray | int) -> np.ndarray | float:
    """``n choose 2`` (elementwise)."""
    return n * (n - 1) / 2.0


def adjusted_rand_index(a: Sequence[Hashable], b: Sequence[Hashable]) -> float:
    """Adjusted Rand index between two labelings of the same items.

    ``ARI = (sum_ij C(n_ij, 2) - E) / (max - E)`` with ``n_ij`` the contingency table,
    ``E = sum_i C(a_i, 2) sum_j C(b_j, 2) / C(n, 2)`` and ``max`` the mean of the two marginal
    sums. Label values are arbitrary (only the partition matters). When the denominator is 0
    (both labelings put everything in one group, or both make all singletons, or n < 2) the
    partitions are identical and the result is 1.

    Raises:
        ValueError: the labelings have different lengths.
    """
    a, b = list(a), list(b)
    if len(a) != len(b):
        raise ValueError(f"labelings have lengths {len(a)} and {len(b)}: they must be equal")
    n = len(a)
    if n < 2:
        return 1.0
    _, ia = np.unique(np.array(a, dtype=object).astype(str), return_inverse=True)
    _, ib = np.unique(np.array(b, dtype=object).astype(str), return_inverse=True)
    table = np.zeros((ia.max() + 1, ib.max() + 1), dtype=np.int64)
    np.add.at(table, (ia, ib), 1)
    index = float(_pairs(table).sum())
    sa, sb = float(_pairs(table.sum(1)).sum()), float(_pairs(table.sum(0)).sum())
    expected = sa * sb / _pairs(n)
    top = 0.5 * (sa + sb)
    if top == expected:
        return 1.0
    return (index - expected) / (top - expected)


def _check_k(k: int, n: int) -> None:
    if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= max(n, 1):
        raise ValueError(f"k={k!r} is invalid: accepted values are integers in [1, {n}]")


def cluster_1d_gaps(values: Sequence[float], k: int) -> list[int]:
    """Labels ``0..k-1`` of scalar ``values``: sorted, cut at the ``k - 1`` widest gaps.

    Label 0 is the group of the smallest values. Equal gaps are cut left to right. With
    fewer than ``k`` distinct values, fewer groups come out (equal values stay together).
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    _check_k(k, len(v))
    if len(v) == 0:
        return []
    order = np.argsort(v, kind="stable")
    gaps = np.diff(v[order])
    cuts = np.argsort(-gaps, kind="stable")[: k - 1]
    cuts = np.sort(cuts[gaps[cuts] > 0])
    labels_sorted = np.zeros(len(v), dtype=np.int64)
    for c in cuts:
        labels_sorted[c + 1 :] += 1
    labels = np.empty(len(v), dtype=np.int64)
    labels[order] = labels_sorted
    return labels.tolist()


def cosine_distance(x: np.ndarray) -> np.ndarray:
    """``[P, P]`` matrix ``1 - cos(x_i, x_j)`` of rows ``x [P, F]``; a zero row is at
    distance 1 from every other row (0 from itself and from other zero rows)."""
    x = np.asarray(x, dtype=np.float64)
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    unit = np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)
    d = 1.0 - unit @ unit.T
    zero = norm[:, 0] == 0
    d[zero, :] = 1.0
    d[:, zero] = 1.0
    d[np.ix_(zero, zero)] = 0.0
    np.fill_diagonal(d, 0.0)
    return np.clip(d, 0.0, 2.0)


def cluster_cosine(x: np.ndarray, k: int) -> list[int]:
    """Labels of rows ``x [P, F]`` in ``k`` groups: average-linkage agglomerative clustering
    on the cosine distance (merge the two groups of least mean pairwise distance, ties to the
    lowest indices, until ``k`` remain). Labels are numbered by each group's first row."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"x has shape {x.shape}: expected [P, F]")
    _check_k(k, len(x))
    d = cosine_distance(x)
    groups: list[list[int]] = [[i] for i in range(len(x))]
    while len(groups) > k:
        best, pair = np.inf, (0, 1)
        for g in range(len(groups)):
            for h in range(g + 1, len(groups)):
                link = d[np.ix_(groups[g], groups[h])].mean()
                if link < best - 1e-12:
                    best, pair = link, (g, h)
        g, h = pair
        groups[g] = sorted(groups[g] + groups[h])
        del groups[h]
    labels = np.empty(len(x), dtype=np.int64)
    for lab, members in enumerate(sorted(groups, key=min)):
        labels[members] = lab
    return labels.tolist()


def ones_direction(features: int) -> np.ndarray:
    """The unit vector ``1 / sqrt(F)`` (the paper's "unitary vector")."""
    if not isinstance(features, int) or features < 1:
        raise ValueError(f"features={features!r} is invalid: accepted values are integers >= 1")
    return np.full(features, 1.0 / np.sqrt(features))


def principal_direction(x: np.ndarray) -> np.ndarray:
    """First principal direction of the normalized rows of ``x [..., F]`` (zero rows left
    out), sign fixed so that its largest-magnitude entry is positive. A fixed unit vector that
    separates the clusters better than ``ones_direction`` when the states are nearly parallel
    to it."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    keep = np.isfinite(norm[:, 0]) & (norm[:, 0] > 0)
    if not keep.any():
        return ones_direction(x.shape[-1])
    u = x[keep] / norm[keep]
    u = u - u.mean(0)
    if not np.any(u):
        return ones_direction(x.shape[-1])
    _, _, vt = np.linalg.svd(u, full_matrices=False)
    v = vt[0]
    return v if v[np.argmax(np.abs(v))] > 0 else -v


def normalized_projection(x: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """``<x / |x|, u>`` over the last axis of ``x [..., F]`` with ``u = direction / |direction|``;
    NaN where ``x = 0`` (a disabled agent's zeroed state, or an empty state)."""
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(direction, dtype=np.float64)
    if u.shape != (x.shape[-1],) or not np.linalg.norm(u) > 0:
        raise ValueError(f"direction has shape {u.shape}: expected a non-zero ({x.shape[-1]},)")
    u = u / np.linalg.norm(u)
    norm = np.linalg.norm(x, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (x @ u) / norm
    return np.where(norm > 0, out, np.nan)


def reallocation_time(
    covered: Sequence[bool], drain_step: int, dt: float, hold: int = 1
) -> float | None:
    """Seconds from a drain until the team covers every consumer again.

    ``covered[k]`` is the coverage after environment step ``k`` (every consumer with
    outstanding demand has an active agent inside its area); the drain is applied at the
    start of step ``drain_step``. The result is ``(k* - drain_step) * dt`` with ``k*`` the
    first step ``>= drain_step`` that starts a run of at least ``hold`` covered steps (a run
    that lasts until the end of the timeline counts even if shorter). So 0 means the drain
    left every consumer covered; ``None`` means the team never covers every consumer again
    within the timeline (flag it as "not re-covered", i.e. an infinite time).

    Raises:
        ValueError: ``drain_step`` outside ``[0, len(covered))``, ``dt <= 0`` or ``hold < 1``.
    """
    cov = [bool(c) for c in covered]
    if not isinstance(drain_step, int) or not 0 <= drain_step < len(cov):
        raise ValueError(
            f"drain_step={drain_step!r} is invalid: accepted values are integers in [0, {len(cov)})"
        )
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r} is invalid: accepted values are finite numbers > 0")
    if not isinstance(hold, int) or hold < 1:
        raise ValueError(f"hold={hold!r} is invalid: accepted values are integers >= 1")
    n, run = len(cov), 0
    starts = [False] * n  # starts[k]: a qualifying covered run begins at step k
    for k in range(n - 1, drain_step - 1, -1):
        run = run + 1 if cov[k] else 0  # covered steps from k on
        starts[k] = run >= hold or (run > 0 and run == n - k)
    for k in range(drain_step, n):
        if starts[k]:
            return (k - drain_step) * float(dt)
    return None


def co_cluster_jaccard(before: Sequence[Hashable], after: Sequence[Hashable], i: int) -> float:
    """How much of item ``i``'s cluster it keeps between two labelings of the same items: the
    Jaccard index ``|A & B| / |A | B|`` of the *other* items sharing ``i``'s label in
    ``before`` (A) and in ``after`` (B); 1 when both sets are empty (``i`` alone both times).
    Label values are arbitrary: only who is grouped with ``i`` matters.

    Raises:
        ValueError: the labelings have different lengths, or ``i`` is not an item index.
    """
    a, b = list(before), list(after)
    if len(a) != len(b):
        raise ValueError(f"labelings have lengths {len(a)} and {len(b)}: expected equal")
    if not isinstance(i, int) or not 0 <= i < len(a):
        raise ValueError(f"i={i!r} is invalid: accepted values are integers in [0, {len(a)})")
    mates_a = {j for j in range(len(a)) if j != i and a[j] == a[i]}
    mates_b = {j for j in range(len(b)) if j != i and b[j] == b[i]}
    union = mates_a | mates_b
    return 1.0 if not union else len(mates_a & mates_b) / len(union)
