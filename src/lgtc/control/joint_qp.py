"""Centralized collision avoidance: one joint QP over all agents of one environment.

    min_u  sum_i |u_i - u_ref_i|^2
    s.t.   2 (p_i - p_j)^T (u_i - u_j) >= -gamma h_ij     for every pair closer than r_prune,
           c_k^T u_i <= b                                 (inner polytope of |u_i|_2 <= v_max),
           lo_i <= u_i <= hi_i                            (arena walls, |u_i|_inf <= v_max),

with ``h_ij = |p_i - p_j|^2 - d_s^2``. Pairs farther apart than ``r_prune``
(``lgtc.control.common.pruning_radius``) satisfy their constraint for every admissible
command, so leaving them out is exact. When ``u_ref`` already satisfies every pair
constraint it is returned unchanged (it is then optimal but for the polytope, which is only
an inner approximation of the speed ball); agents in no close pair keep ``u_ref`` (the QP
decouples). If the QP is infeasible (a pair already far inside ``d_s``), it is re-solved
with a penalized slack per pair constraint. Solved with ``qpsolvers`` (daqp: dense,
exact active-set; or osqp).
"""

from __future__ import annotations

import numpy as np
import qpsolvers


class JointQP:
    """Joint CBF-QP of one environment; ``solve`` works on numpy float64 arrays."""

    def __init__(
        self,
        safe_distance: float,
        gamma: float,
        v_max: float,
        dt: float,
        prune_radius: float,
        poly_dirs: np.ndarray,
        poly_bound: float,
        solver: str = "daqp",
        slack_weight: float = 1e4,
        arena: float = 1.0,
    ) -> None:
        self.ds2, self.gamma, self.v_max, self.dt = safe_distance**2, gamma, v_max, dt
        self.r_prune, self.solver, self.slack_weight = prune_radius, solver, slack_weight
        self.dirs, self.bound, self.arena = poly_dirs, poly_bound, arena
        self.n_qp = 0  # QPs actually solved (for profiling)
        self.n_slack = 0  # of which needed the slack fallback

    def pairs(self, pos: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index arrays ``(i, j)``, ``i < j``, of active pairs closer than the pruning radius."""
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        close = np.triu(d < self.r_prune, k=1) & active[:, None] & active[None, :]
        return np.nonzero(close)

    def solve(self, pos: np.ndarray, u_ref: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Safe commands ``[N, n]`` for ``pos``, ``u_ref`` ``[N, n]``, ``active [N]`` (bool).

        Inactive agents are ignored (they left the game) and get zero.
        """
        u = np.where(active[:, None], u_ref, 0.0)
        i, j = self.pairs(pos, active)
        if len(i) == 0:
            return u
        dp = pos[i] - pos[j]  # [E, n]
        h = (dp * dp).sum(-1) - self.ds2
        lhs = 2 * (dp * (u[i] - u[j])).sum(-1)
        walls_ok = (np.abs(pos + self.dt * u) <= self.arena).all()
        if (lhs >= -self.gamma * h).all() and walls_ok:
            return u
        agents = np.unique(np.concatenate([i, j]))
        loc = -np.ones(len(pos), dtype=np.int64)
        loc[agents] = np.arange(len(agents))
        x = self._qp(pos[agents], u[agents], loc[i], loc[j], dp, h)
        u[agents] = x
        return u

    def _qp(
        self,
        pos: np.ndarray,
        u_ref: np.ndarray,
        li: np.ndarray,
        lj: np.ndarray,
        dp: np.ndarray,
        h: np.ndarray,
    ) -> np.ndarray:
        q, n = pos.shape
        nv, E, L = q * n, len(li), len(self.dirs)
        G_pair = np.zeros((E, nv))
        for k in range(n):
            G_pair[np.arange(E), li * n + k] = -2 * dp[:, k]
            G_pair[np.arange(E), lj * n + k] = 2 * dp[:, k]
        h_pair = self.gamma * h
        G_speed = np.zeros((q * L, nv))
        for a in range(q):
            G_speed[a * L : (a + 1) * L, a * n : (a + 1) * n] = self.dirs
        h_speed = np.full(q * L, self.bound)
        lo = np.maximum((-self.arena - pos) / self.dt, -self.v_max).reshape(-1)
        hi = np.minimum((self.arena - pos) / self.dt, self.v_max).reshape(-1)
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)  # u = 0 always admissible
        self.n_qp += 1
        x = qpsolvers.solve_qp(
            np.eye(nv),
            -u_ref.reshape(-1),
            np.vstack([G_pair, G_speed]),
            np.concatenate([h_pair, h_speed]),
            lb=lo,
            ub=hi,
            solver=self.solver,
        )
        if x is None:  # infeasible: soften the pair constraints with penalized slacks
            self.n_slack += 1
            P = np.diag(np.concatenate([np.ones(nv), np.full(E, self.slack_weight)]))
            G = np.block([[G_pair, -np.eye(E)], [G_speed, np.zeros((q * L, E))]])
            x = qpsolvers.solve_qp(
                P,
                np.concatenate([-u_ref.reshape(-1), np.zeros(E)]),
                G,
                np.concatenate([h_pair, h_speed]),
                lb=np.concatenate([lo, np.zeros(E)]),
                ub=np.concatenate([hi, np.full(E, 1e9)]),
                solver=self.solver,
            )
            x = np.zeros(nv) if x is None else x[:nv]
        return x.reshape(q, n)
