"""Helpers shared by the controllers: validation, the saturated proportional law and the
single-integrator CBF geometry.

Discrete-time safety of the quadratic barrier (used by both the centralized expert and the
decentralized filter). With ``h_ij = |p_i - p_j|^2 - d_s^2`` and the single-integrator step
``p+ = p + dt u``,

    h_ij(t + dt) = h_ij + 2 dt (p_i - p_j)^T (u_i - u_j) + dt^2 |u_i - u_j|^2
                >= h_ij + 2 dt (p_i - p_j)^T (u_i - u_j),

so the continuous CBF condition ``2 (p_i - p_j)^T (u_i - u_j) >= -gamma h_ij`` gives
``h_ij(t + dt) >= (1 - gamma dt) h_ij(t)``: with ``0 < gamma dt <= 1`` a safe pair stays safe
*exactly* in discrete time (not only as dt -> 0), and an unsafe pair never gets closer.
"""

from __future__ import annotations

import math

import torch

from lgtc.control.cbf_config import pruning_radius
from lgtc.validation import is_number, require

__all__ = ["is_number", "pruning_radius", "require"]


def saturate(u: torch.Tensor, v_max: float) -> torch.Tensor:
    """Scale each vector of ``u[..., n]`` radially so that ``|u|_2 <= v_max``.

    Vectors already inside the ball are returned bit-identical (multiplied by exactly 1).
    """
    speed = u.norm(dim=-1, keepdim=True)
    return u * (v_max / speed.clamp_min(v_max))


def p_control(pos: torch.Tensor, target: torch.Tensor, gain: float, v_max: float) -> torch.Tensor:
    """Proportional law ``u = gain (target - pos)`` saturated radially at ``v_max``.

    ``pos``, ``target``: ``[B, N, n]``; returns ``[B, N, n]``. With ``gain * dt <= 1`` one step
    never overshoots the target, so an agent aimed at a point inside an area stops inside it.
    """
    return saturate(gain * (target - pos), v_max)


def wall_bounds(
    pos: torch.Tensor, dt: float, half_width: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Velocity bounds ``lo <= u <= hi`` (each ``[B, N, n]``) that keep ``pos + dt u`` inside the
    arena ``[-half_width, half_width]^n``, so the env's projection back into Q never moves an
    agent (which would void the CBF guarantee). ``u = 0`` always satisfies them."""
    return (-half_width - pos) / dt, (half_width - pos) / dt


def speed_polytope(dim: int, v_max: float, sides: int = 16) -> tuple[torch.Tensor, float]:
    """An inner polytope approximation ``{u : c_k^T u <= b}`` of the ball ``|u|_2 <= v_max``.

    ``dim = 2``: the regular ``sides``-gon inscribed in the circle (``b = v_max cos(pi/sides)``).
    ``dim = 3``: the 26 directions of ``{-1, 0, 1}^3 \\ 0`` (normalized); ``b`` is set so that
    every vertex lies on the sphere (computed by enumerating vertices). Returns
    ``(c [L, dim] float64, b)``; every point of the polytope satisfies ``|u|_2 <= v_max``.
    """
    if dim == 2:
        ang = torch.arange(sides, dtype=torch.float64) * (2 * math.pi / sides)
        return torch.stack([ang.cos(), ang.sin()], dim=-1), v_max * math.cos(math.pi / sides)
    if dim != 3:
        raise ValueError(f"dim={dim!r} is invalid: accepted values are 2 or 3")
    grid = torch.cartesian_prod(*[torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64)] * 3)
    c = grid[grid.abs().sum(-1) > 0]
    c = c / c.norm(dim=-1, keepdim=True)
    # Largest vertex norm of {c^T u <= 1}: vertices solve 3 active rows and satisfy the rest.
    idx = torch.combinations(torch.arange(len(c)), 3)
    A = c[idx]  # [T, 3, 3]
    ok = torch.linalg.det(A).abs() > 1e-9
    verts = torch.linalg.solve(A[ok], torch.ones(int(ok.sum()), 3, dtype=torch.float64))
    feas = (verts @ c.T <= 1 + 1e-9).all(-1)
    r_max = verts[feas].norm(dim=-1).max().item()
    return c, v_max / r_max
