"""Shared helpers of the lgtc.assign tests: instance generators and a brute-force Eq. QP."""

from __future__ import annotations

import itertools

import numpy as np


def literal_objective(
    so: np.ndarray, de: np.ndarray, dist: np.ndarray, a: np.ndarray
) -> np.ndarray:
    """Eq. QP (the paper's Eq. 3) written literally with a 0/1 matrix, for many assignments at once.

    ``so`` [N, K], ``de`` [M, K], ``dist`` [N, M], ``a`` [..., N] (-1: inactive) -> [...].
    ``l1 = ||de - A^T so||_F^2``, ``l2 = ||(dist o (sum_l so_l) 1^T + so (1/de)^T) o A||_1``.
    """
    m = de.shape[0]
    onehot = (a[..., None] == np.arange(m)).astype(float)  # [..., N, M]
    l1 = ((de - np.einsum("...nm,nk->...mk", onehot, so)) ** 2).sum(axis=(-1, -2))
    inv = np.where(de > 0, 1.0 / np.where(de > 0, de, 1.0), 0.0)
    cost = dist * so.sum(axis=1, keepdims=True) + so @ inv.T
    l2 = (onehot * cost).sum(axis=(-1, -2))
    return l1 + l2


def brute_force(so: np.ndarray, de: np.ndarray, dist: np.ndarray, act: np.ndarray) -> float:
    """Optimum of Eq. QP by enumeration (column constraint only with >= M active agents)."""
    n, m = dist.shape
    idx = np.flatnonzero(act)
    combos = np.array(list(itertools.product(range(m), repeat=idx.size)), dtype=np.int64)
    combos = combos.reshape(m**idx.size, idx.size)
    if idx.size >= m:
        used = (combos[:, :, None] == np.arange(m)).any(axis=1).all(axis=1)
        combos = combos[used]
    a = np.full((combos.shape[0], n), -1, dtype=np.int64)
    a[:, idx] = combos
    return float(literal_objective(so, de, dist, a).min())


def general_instance(rng: np.random.Generator, n: int, m: int, k: int):
    """A random instance with varied structure: sparse supplies and demands, zero-supply
    agents, duplicate agents, one-kind cases, cheap deliveries and inactive agents.

    Returns ``(so [n, k], de [m, k], dist [n, m], active [n])``.
    """
    so = rng.uniform(0.05, 1.0, (n, k)) * (rng.random((n, k)) < rng.uniform(0.3, 1.0))
    de = rng.uniform(0.2, 1.0, (m, k)) * (rng.random((m, k)) < rng.uniform(0.4, 1.0))
    p = rng.uniform(-1, 1, (n, 2))
    q = rng.uniform(-1, 1, (m, 2))
    if rng.random() < 0.3:  # zero-supply agents
        so[rng.random(n) < 0.3] = 0.0
    if rng.random() < 0.3 and n > 1:  # duplicate agents (ties)
        src = rng.integers(n)
        dup = rng.choice(n, size=rng.integers(1, n), replace=True)
        so[dup] = so[src]
        p[dup] = p[src]
    if rng.random() < 0.1:  # every agent carries the same supply
        so[:] = so[0]
    dist = np.linalg.norm(p[:, None] - q[None], axis=-1)
    if rng.random() < 0.3:  # cheap deliveries: a component's value can then be negative
        so *= rng.uniform(0.1, 0.6)
        dist *= rng.uniform(0.05, 0.5)
    active = np.ones(n, dtype=bool)
    if rng.random() < 0.3:
        active = rng.random(n) < 0.7
    return so, de, dist, active
