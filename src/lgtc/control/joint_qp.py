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

import ctypes

import numpy as np
import qpsolvers

#: daqp's constraint-sense type (converted once: the conversion costs more than a small QP).
_C_INT = np.dtype(ctypes.c_int)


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

    def solve(self, pos: np.ndarray, u_ref: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Safe commands ``[N, n]`` for one environment: ``pos, u_ref [N, n]``, ``active [N]``
        (``solve_batch`` of a batch of one)."""
        return self.solve_batch(pos[None], u_ref[None], active[None])[0]

    def solve_batch(self, pos: np.ndarray, u_ref: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Safe commands ``[B, N, n]`` for every environment at once: ``pos, u_ref [B, N, n]``,
        ``active [B, N]`` (bool; inactive agents left the game: they are ignored and get 0).
        The close pairs and the test that ``u_ref`` already satisfies them (and the walls) are
        computed for the whole batch; a QP is solved only in the environments that fail it,
        each on its own (the expert's per-step cost in training)."""
        u = np.where(active[..., None], u_ref, 0.0)
        d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)  # [B, N, N]
        close = np.triu(d < self.r_prune, k=1) & active[:, :, None] & active[:, None, :]
        b, i, j = np.nonzero(close)  # row-major: each env's pairs together, in row order
        if len(b) == 0:
            return u
        dp = pos[b, i] - pos[b, j]  # [E, n]
        h = (dp * dp).sum(-1) - self.ds2
        lhs = 2 * (dp * (u[b, i] - u[b, j])).sum(-1)
        bad = np.zeros(len(pos), dtype=bool)
        bad[b[~(lhs >= -self.gamma * h)]] = True  # a pair constraint fails
        walls = ~(np.abs(pos + self.dt * u) <= self.arena).all(axis=(1, 2))
        bad |= walls & (np.bincount(b, minlength=len(pos)) > 0)  # walls only with a close pair
        start = np.searchsorted(b, np.arange(len(pos) + 1))  # env e's pairs: start[e]:start[e+1]
        for e in np.flatnonzero(bad):
            s = slice(start[e], start[e + 1])
            ie, je = i[s], j[s]
            mark = np.zeros(pos.shape[1], dtype=bool)
            mark[ie], mark[je] = True, True
            agents = np.flatnonzero(mark)  # np.unique of the pairs' agents
            loc = -np.ones(pos.shape[1], dtype=np.int64)
            loc[agents] = np.arange(len(agents))
            u[e, agents] = self._qp(pos[e, agents], u[e, agents], loc[ie], loc[je], dp[s], h[s])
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
        G = np.zeros((E + q * L, nv))  # [pair rows; speed rows]
        rows, k = np.arange(E)[:, None], np.arange(n)
        G[rows, li[:, None] * n + k] = -2 * dp
        G[rows, lj[:, None] * n + k] = 2 * dp
        speed = G[E:].reshape(q, L, q, n)  # a view: agent a's polytope rows on its velocity
        speed[np.arange(q), :, np.arange(q), :] = self.dirs
        h_all = np.full(E + q * L, self.bound)
        h_all[:E] = self.gamma * h
        lo = np.maximum((-self.arena - pos) / self.dt, -self.v_max).reshape(-1)
        hi = np.minimum((self.arena - pos) / self.dt, self.v_max).reshape(-1)
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)  # u = 0 always admissible
        self.n_qp += 1
        x = self._solve(np.eye(nv), -u_ref.reshape(-1), G, h_all, lo, hi)
        if x is None:  # infeasible: soften the pair constraints with penalized slacks
            self.n_slack += 1
            P = np.diag(np.concatenate([np.ones(nv), np.full(E, self.slack_weight)]))
            Gs = np.block([[G[:E], -np.eye(E)], [G[E:], np.zeros((q * L, E))]])
            x = self._solve(
                P,
                np.concatenate([-u_ref.reshape(-1), np.zeros(E)]),
                Gs,
                h_all,
                np.concatenate([lo, np.zeros(E)]),
                np.concatenate([hi, np.full(E, 1e9)]),
            )
            x = np.zeros(nv) if x is None else x[:nv]
        return x.reshape(q, n)

    def _solve(
        self,
        P: np.ndarray,
        q: np.ndarray,
        G: np.ndarray,
        h: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> np.ndarray | None:
        """``min 1/2 x'Px + q'x  s.t.  Gx <= h, lb <= x <= ub``; None if no solution. daqp is
        called directly with the arrays ``qpsolvers``' daqp interface builds (the bounds as its
        first rows, ``-1e30`` as the inequalities' lower side: the same solution bit for bit,
        without the interface's per-call checks); another solver goes through ``qpsolvers``."""
        if self.solver != "daqp":
            return qpsolvers.solve_qp(P, q, G, h, lb=lb, ub=ub, solver=self.solver)
        import daqp

        ms, mi = len(lb), len(h)
        upper = np.concatenate([ub, h])
        lower = np.concatenate([lb, np.full(mi, -1e30)])
        sense = np.zeros(ms + mi, dtype=_C_INT)
        x, _, exitflag, _ = daqp.solve(P, q, G, upper, lower, sense, primal_start=None)
        return x if exitflag > 0 else None
