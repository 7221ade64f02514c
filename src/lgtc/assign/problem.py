"""Shared pieces of the assignment problem, Eq. QP (docs/semantics.md §3): validation, costs,
objective.

For one instance with supplies ``so`` [N, K], demands ``de`` [M, K] and agent-to-consumer
distances ``dist`` [N, M], an assignment maps every active agent ``i`` to one consumer ``a_i``.
Its objective (Eq. QP) is ``l1 + l2`` with

- ``l1 = sum_m sum_l (de_ml - sum_{i: a_i = m} so_il)^2`` (demand mismatch),
- ``l2 = sum_i c_{i, a_i}``, ``c_im = dist_im * sum_l so_il + sum_{l: de_ml > 0} so_il / de_ml``.

Terms with ``de_ml = 0`` are skipped in ``1 / de`` (the literal reading of Eq. (3)); the
environment passes demands floored at ``EnvConfig.assign_demand_floor`` (docs/semantics.md §3).
"""

from __future__ import annotations

import numpy as np
import torch

from ._kernels import bad_value

METHODS = ("exact", "scip", "bounded", "auto")

#: ``method="auto"``: instances with at most this many active agents go to "exact" (measured
#: milliseconds up to N = 40, M = 10 in ``benchmarks/assign_speed.py``), others to "bounded".
AUTO_EXACT_MAX_AGENTS = 40


def check_inputs(
    supply: torch.Tensor,
    demand: torch.Tensor,
    dist: torch.Tensor,
    active: torch.Tensor | None,
    method: str,
    time_limit: float | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate the arguments of ``solve_assignment`` and return float64/bool numpy arrays.

    Returns C-contiguous ``(so [B, N, K], de [B, M, K], dist [B, N, M], active [B, N])`` on the
    CPU (views of the inputs where possible: read them, do not write them).
    Raises ``ValueError`` (or ``TypeError``) naming the offending argument.
    """
    if method not in METHODS:
        raise ValueError(f"method={method!r} is not supported: accepted values are {METHODS}")
    if time_limit is not None:
        if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float)):
            raise TypeError(f"time_limit must be a number of seconds or None, got {time_limit!r}")
        if not np.isfinite(time_limit) or time_limit <= 0:
            raise ValueError(f"time_limit must be a finite number > 0 or None, got {time_limit!r}")
    arrays = {}
    for name, t in (("supply", supply), ("demand", demand), ("dist", dist)):
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if not t.is_floating_point():
            raise TypeError(f"{name} must have a floating-point dtype, got {t.dtype}")
        if t.dim() != 3:
            raise ValueError(f"{name} must be 3-D, got shape {tuple(t.shape)}")
        # read only below: no copy unless the dtype, device or layout asks for one
        if t.requires_grad:
            t = t.detach()
        if t.dtype != torch.float64 or not t.is_cpu:
            t = t.to("cpu", torch.float64)
        a = np.ascontiguousarray(t.numpy())
        bad = bad_value(a)
        if bad:
            what = ("NaN", "infinite", "negative")[bad - 1]
            raise ValueError(f"{name} contains {what} values (it must be finite and >= 0)")
        arrays[name] = a
    so, de, d = arrays["supply"], arrays["demand"], arrays["dist"]
    b, n, k = so.shape
    if de.shape[0] != b or de.shape[2] != k:
        raise ValueError(
            f"demand must have shape [B={b}, M, K={k}] matching supply {so.shape}, got {de.shape}"
        )
    m = de.shape[1]
    if d.shape != (b, n, m):
        raise ValueError(f"dist must have shape [B, N, M] = {(b, n, m)}, got {d.shape}")
    if active is None:
        act = np.ones((b, n), dtype=bool)
    else:
        if not isinstance(active, torch.Tensor):
            raise TypeError(f"active must be a torch.Tensor or None, got {type(active).__name__}")
        if active.dtype != torch.bool:
            raise TypeError(f"active must have dtype torch.bool, got {active.dtype}")
        if tuple(active.shape) != (b, n):
            raise ValueError(f"active must have shape [B, N] = {(b, n)}, got {tuple(active.shape)}")
        act = np.ascontiguousarray(active.detach().cpu().numpy())  # bool: no gradient
    if m == 0 and act.any():
        raise ValueError("demand has M = 0 consumers but some agents are active")
    return so, de, d, act


def agent_costs(so: np.ndarray, de: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Linear cost ``c_im`` of Eq. QP's ``l2`` for one instance.

    ``so`` [N, K], ``de`` [M, K], ``dist`` [N, M] -> ``c`` [N, M] float64 with
    ``c_im = dist_im * sum_l so_il + sum_{l: de_ml > 0} so_il / de_ml``.
    """
    inv = np.zeros_like(de)
    pos = de > 0
    inv[pos] = 1.0 / de[pos]
    return dist * so.sum(axis=1)[:, None] + so @ inv.T


def objective(so: np.ndarray, de: np.ndarray, dist: np.ndarray, assignment: np.ndarray) -> float:
    """``l1 + l2`` of Eq. QP for one instance; ``assignment`` [N] with -1 for inactive agents."""
    sel = assignment >= 0
    idx = assignment[sel]
    delivered = np.zeros_like(de)
    np.add.at(delivered, idx, so[sel])
    l1 = float(((de - delivered) ** 2).sum())
    c = agent_costs(so[sel], de, dist[sel])
    l2 = float(c[np.arange(idx.size), idx].sum())
    return l1 + l2


def batch_objective(
    so: np.ndarray, de: np.ndarray, dist: np.ndarray, assignment: np.ndarray
) -> np.ndarray:
    """``l1 + l2`` of Eq. QP for a batch.

    ``so`` [B, N, K], ``de`` [B, M, K], ``dist`` [B, N, M], ``assignment`` [B, N] (-1 for
    inactive agents) -> [B] float64.
    """
    b, n, _ = so.shape
    m = de.shape[1]
    onehot = np.zeros((b, n, m))
    bi, ni = np.nonzero(assignment >= 0)
    onehot[bi, ni, assignment[bi, ni]] = 1.0
    delivered = np.einsum("bnm,bnk->bmk", onehot, so)
    l1 = ((de - delivered) ** 2).sum(axis=(1, 2))
    inv = np.zeros_like(de)
    pos = de > 0
    inv[pos] = 1.0 / de[pos]
    c = dist * so.sum(axis=2)[:, :, None] + np.einsum("bnk,bmk->bnm", so, inv)
    l2 = (c * onehot).sum(axis=(1, 2))
    return l1 + l2


def finish(obj: np.ndarray, proven: np.ndarray, lower: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(optimal [B], gap [B])`` from objectives, proofs and lower bounds (all [B]).

    ``gap = max(objective - lower, 0)``; a gap within ``1e-9 max(1, |objective|)`` is a proof
    of optimality too; ``gap = 0`` exactly where ``optimal``.
    """
    gap = np.maximum(obj - lower, 0.0)
    optimal = proven | (gap <= 1e-9 * np.maximum(1.0, np.abs(obj)))
    return optimal, np.where(optimal, 0.0, gap)
