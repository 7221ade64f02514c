"""Random Eq. QP instances drawn like an environment reset (docs/semantics.md §1), for tests and
benchmarks."""

from __future__ import annotations

import numpy as np


def random_instances(
    rng: np.random.Generator,
    batch: int,
    n_agents: int,
    n_consumers: int,
    n_kinds: int = 4,
    kinds_per_consumer: int = 2,
    kinds_per_agent: int = 1,
    dim: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw ``batch`` instances like a reset of the environment.

    Consumers sit uniformly in ``[-1, 1]^dim`` and demand ``kinds_per_consumer`` distinct kinds,
    each ``U(0.5, 1)``. Agents sit uniformly in ``[-1, 1]^dim`` and carry ``kinds_per_agent``
    distinct demanded kinds, each ``U(0.3, 1)``; every demanded kind is carried by some agent
    (when ``n_agents`` allows), and supplies are scaled per kind so that
    ``sum_i so_il <= sum_m de_ml``.

    Returns ``(supply [B, N, K], demand [B, M, K], dist [B, N, M])`` float64 numpy arrays.
    """
    if kinds_per_consumer > n_kinds or kinds_per_agent > n_kinds:
        raise ValueError("kinds_per_consumer and kinds_per_agent must be <= n_kinds")
    so = np.zeros((batch, n_agents, n_kinds))
    de = np.zeros((batch, n_consumers, n_kinds))
    dist = np.zeros((batch, n_agents, n_consumers))
    for b in range(batch):
        for m in range(n_consumers):
            kinds = rng.choice(n_kinds, kinds_per_consumer, replace=False)
            de[b, m, kinds] = rng.uniform(0.5, 1.0, kinds_per_consumer)
        demanded = np.flatnonzero(de[b].sum(axis=0) > 0)
        first = rng.permutation(demanded)
        for i in range(n_agents):
            r = min(kinds_per_agent, demanded.size)
            if i < first.size:  # make sure every demanded kind is carried
                rest = np.setdiff1d(demanded, [first[i]])
                kinds = np.concatenate([[first[i]], rng.choice(rest, r - 1, replace=False)])
            else:
                kinds = rng.choice(demanded, r, replace=False)
            so[b, i, kinds.astype(int)] = rng.uniform(0.3, 1.0, r)
        tot_s, tot_d = so[b].sum(axis=0), de[b].sum(axis=0)
        scale = np.where(tot_s > tot_d, tot_d / np.maximum(tot_s, 1e-300), 1.0)
        so[b] *= scale
        p = rng.uniform(-1.0, 1.0, (n_agents, dim))
        q = rng.uniform(-1.0, 1.0, (n_consumers, dim))
        dist[b] = np.linalg.norm(p[:, None, :] - q[None, :, :], axis=-1)
    return so, de, dist
