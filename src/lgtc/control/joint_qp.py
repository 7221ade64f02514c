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
        self._speed: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # _speed_rows by q

    def solve(self, pos: np.ndarray, u_ref: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Safe commands ``[N, n]`` for one environment: ``pos, u_ref [N, n]``, ``active [N]``
        (``solve_batch`` of a batch of one)."""
        return self.solve_batch(pos[None], u_ref[None], active[None])[0]

    def close_pairs(self, pos: np.ndarray, u: np.ndarray, active: np.ndarray):
        """The batch's pairs closer than ``r_prune`` and whether ``u`` is already safe:
        ``(b, i, j, dp, h, bad)`` with each pair's env and agents ``[E]`` (row-major: each
        env's pairs together), ``dp = p_i - p_j [E, n]``, ``h_ij [E]`` and ``bad [B]``: a pair
        constraint fails, or a command leaves the arena in an env with a close pair."""
        d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)  # [B, N, N]
        close = np.triu(d < self.r_prune, k=1) & active[:, :, None] & active[:, None, :]
        b, i, j = np.nonzero(close)  # row-major: each env's pairs together, in row order
        dp = pos[b, i] - pos[b, j]  # [E, n]
        h = (dp * dp).sum(-1) - self.ds2
        lhs = 2 * (dp * (u[b, i] - u[b, j])).sum(-1)
        bad = np.zeros(len(pos), dtype=bool)
        bad[b[~(lhs >= -self.gamma * h)]] = True  # a pair constraint fails
        walls = ~(np.abs(pos + self.dt * u) <= self.arena).all(axis=(1, 2))
        bad |= walls & (np.bincount(b, minlength=len(pos)) > 0)  # walls only with a close pair
        return b, i, j, dp, h, bad

    def solve_batch(self, pos: np.ndarray, u_ref: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Safe commands ``[B, N, n]`` for every environment at once: ``pos, u_ref [B, N, n]``,
        ``active [B, N]`` (bool; inactive agents left the game: they are ignored and get 0).
        The close pairs and the test that ``u_ref`` already satisfies them (and the walls) are
        computed for the whole batch (``close_pairs``), and so are the QPs' pair rows and
        bounds; a QP is solved only in the environments that fail the test, each on its own
        (the expert's per-step cost in training)."""
        u = np.where(active[..., None], u_ref, 0.0)
        b, i, j, dp, h, bad = self.close_pairs(pos, u, active)
        if len(b) == 0:
            return u
        start = np.searchsorted(b, np.arange(len(pos) + 1))  # env e's pairs: start[e]:start[e+1]
        mark = np.zeros(active.shape, dtype=bool)  # [B, N] the agents in a close pair
        mark[b, i], mark[b, j] = True, True
        loc = np.cumsum(mark, axis=1) - 1  # an agent's index among its env's marked agents
        n = pos.shape[-1]
        rows, k = np.arange(len(b))[:, None], np.arange(n)
        pair_rows = np.zeros((len(b), pos.shape[1] * n))  # [E, N n] on the local variables
        pair_rows[rows, loc[b, i][:, None] * n + k] = -2 * dp
        pair_rows[rows, loc[b, j][:, None] * n + k] = 2 * dp
        g_h = self.gamma * h
        lo = np.minimum(np.maximum((-self.arena - pos) / self.dt, -self.v_max), 0.0)
        hi = np.maximum(np.minimum((self.arena - pos) / self.dt, self.v_max), 0.0)
        for e in np.flatnonzero(bad):  # u = 0 is always inside [lo, hi]
            s, agents = slice(start[e], start[e + 1]), np.flatnonzero(mark[e])
            q = len(agents)
            speed, bound = self._speed_rows(q)
            G = np.concatenate([pair_rows[s, : q * n], speed])  # [pair rows; speed rows]
            h_all = np.concatenate([g_h[s], bound])
            u[e, agents] = self._qp(G, h_all, u[e, agents], lo[e, agents], hi[e, agents])
        return u

    def _speed_rows(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """The polytope rows ``[q L, q n]`` of ``q`` agents (agent a's rows on its velocity)
        and their bounds ``[q L]`` (built once per ``q``)."""
        if q not in self._speed:
            L, n = self.dirs.shape
            rows = np.zeros((q, L, q, n))
            rows[np.arange(q), :, np.arange(q), :] = self.dirs
            self._speed[q] = (rows.reshape(q * L, q * n), np.full(q * L, self.bound))
        return self._speed[q]

    def _qp(
        self, G: np.ndarray, h_all: np.ndarray, u_ref: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        """One environment's QP on its ``q`` agents in close pairs: ``G [E + q L, q n]`` and
        ``h_all`` its rows and bounds, ``u_ref, lo, hi [q, n]``; the commands ``[q, n]``."""
        q, n = u_ref.shape
        nv = q * n
        E = len(G) - q * len(self.dirs)
        lo, hi = lo.reshape(-1), hi.reshape(-1)
        self.n_qp += 1
        x = self._solve(np.eye(nv), -u_ref.reshape(-1), G, h_all, lo, hi)
        if x is None:  # infeasible: soften the pair constraints with penalized slacks
            self.n_slack += 1
            P = np.diag(np.concatenate([np.ones(nv), np.full(E, self.slack_weight)]))
            Gs = np.block([[G[:E], -np.eye(E)], [G[E:], np.zeros((len(G) - E, E))]])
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
