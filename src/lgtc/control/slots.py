"""Parking slots inside a consumer's area, so that every agent sent to the same consumer can
sit inside its radius ``R`` while keeping the safety distance from the others.

Layouts for ``k`` agents (offsets from the consumer centre, in the x-y plane; in 3-D the
slots share the consumer's height): one agent at the centre; ``k`` agents on a ring of radius
``s / (2 sin(pi / k))`` (neighbouring slots ``s`` apart) when it fits within ``R - margin``;
else the centre plus a ring of ``k - 1``. Beyond the area's capacity (with ``R = 0.15``,
``s = 0.12``, ``margin = 0.01``: 8 agents) the extra agents get waiting slots on a ring just
outside the area; agents carrying something get the inside slots first.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment


def _ring(k: int, radius: float, phase: float = 0.0) -> np.ndarray:
    ang = phase + 2 * math.pi * np.arange(k) / k
    return radius * np.stack([np.cos(ang), np.sin(ang)], axis=-1)


def _ring_radius(k: int, spacing: float) -> float:
    return 0.0 if k <= 1 else spacing / (2 * math.sin(math.pi / k))


def _fits(k: int, rmax: float, spacing: float) -> str | None:
    """Which layout holds ``k`` slots within ``rmax``: 'ring', 'centre+ring' or None."""
    if k <= 1:
        return "ring"
    if _ring_radius(k, spacing) <= rmax:
        return "ring"
    r = _ring_radius(k - 1, spacing)
    if r <= rmax and r >= spacing:
        return "centre+ring"
    return None


def capacity(radius: float, spacing: float, margin: float) -> int:
    """Largest number of slots, pairwise ``>= spacing`` apart, within ``radius - margin``."""
    k, rmax = 1, radius - margin
    while k < 64 and _fits(k + 1, rmax, spacing) is not None:
        k += 1
    return k


def slot_offsets(k: int, radius: float, spacing: float, margin: float) -> np.ndarray:
    """``[k, 2]`` slot offsets for ``k >= 1`` agents at a consumer of radius ``radius``.

    The first ``capacity(radius, spacing, margin)`` slots are inside the area; any others lie
    on a waiting ring outside it.
    """
    cap = min(k, capacity(radius, spacing, margin))
    kind = _fits(cap, radius - margin, spacing)
    if cap == 1:
        inner = np.zeros((1, 2))
    elif kind == "ring":
        inner = _ring(cap, _ring_radius(cap, spacing))
    else:
        inner = np.concatenate([np.zeros((1, 2)), _ring(cap - 1, _ring_radius(cap - 1, spacing))])
    extra = k - cap
    if extra == 0:
        return inner
    r_out = max(radius + spacing, _ring_radius(extra, spacing))
    return np.concatenate([inner, _ring(extra, r_out, phase=math.pi / max(extra, 1))])


def assign_slots(
    pos: np.ndarray,
    centre: np.ndarray,
    radius: float,
    useful: np.ndarray,
    spacing: float,
    margin: float,
    arena: float = 1.0,
) -> np.ndarray:
    """Slot positions ``[k, n]`` for the ``k`` agents at ``pos [k, n]`` sent to one consumer.

    Slots are matched to agents by a minimum-total-distance assignment (Hungarian), with the
    waiting slots outside the area costed up for ``useful[k]`` agents (they carry something).
    Slots are clipped into the arena ``[-arena, arena]^n``.
    """
    k, n = pos.shape
    off2 = slot_offsets(k, radius, spacing, margin)
    off = np.zeros((k, n))
    off[:, :2] = off2
    slots = np.clip(centre[None, :] + off, -arena, arena)
    cost = np.linalg.norm(pos[:, None, :] - slots[None, :, :], axis=-1)
    outside = np.linalg.norm(off2, axis=-1) > radius
    cost = cost + 10.0 * (useful[:, None] & outside[None, :])
    rows, cols = linear_sum_assignment(cost)
    out = np.empty_like(slots)
    out[rows] = slots[cols]
    return out
