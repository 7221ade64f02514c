"""The decentralized CBF filter of one agent in NumPy (no torch): what an agent process runs
(``lgtc.deploy.agent``) on a robot's companion computer.

It is ``lgtc.control.cbf`` restricted to one agent's row: the same constraint rows (a
neighbour closer than the pruning radius gives ``2 (p_i - p_j)^T u >= -(gamma / 2)
(|p_i - p_j|^2 - d_s^2)``, a wall closer than ``v_max dt`` gives ``u_k >= (-arena - p_k) / dt``
or ``-u_k >= (p_k - arena) / dt``; walls first, then neighbours by distance), the same exact
projection of ``u_ref`` onto ``{u : a u >= b, |u|_2 <= v_max}`` by enumerating the KKT
candidates (``cbf.project``: ``u_ref`` itself, then the one-row projections and the radial
clip, then every active set with a row violated by ``u_ref``, and the sets with the ball
active), the same least-violation fallback and the final radial clip. Tested against the
batched torch ``CBFFilter`` on random instances (float64 both; they agree to 1e-9).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from lgtc.control.cbf_config import CBFConfig  # torch-free: the batched filter's config

_TINY = 1e-18


def rows(cfg: CBFConfig, pos: np.ndarray, nbr_pos: np.ndarray,
         margin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The constraint rows ``(a [C, n], b [C])`` of an agent at ``pos [n]`` with neighbours at
    ``nbr_pos [J, n]``: the walls closer than ``v_max dt``, then the neighbours within the
    pruning radius, nearest first. ``margin [J]`` (None: 0) widens a neighbour's safety
    distance to ``d_s + margin_j`` (a silent one known only where it last was)."""
    n = len(pos)
    ra, rb = [], []
    if cfg.arena is not None:
        lo, hi = (-cfg.arena - pos) / cfg.dt, (cfg.arena - pos) / cfg.dt
        eye = np.eye(n)
        ra += [eye[k] for k in range(n) if lo[k] > -cfg.v_max]
        rb += [lo[k] for k in range(n) if lo[k] > -cfg.v_max]
        ra += [-eye[k] for k in range(n) if hi[k] < cfg.v_max]
        rb += [-hi[k] for k in range(n) if hi[k] < cfg.v_max]
    if len(nbr_pos):
        delta = pos[None] - np.asarray(nbr_pos, np.float64)  # [J, n]
        d2 = (delta * delta).sum(-1)
        extra = np.zeros(len(d2)) if margin is None else np.asarray(margin, np.float64)
        for j in np.argsort(d2, kind="stable"):
            if d2[j] < (cfg.pruning_radius + extra[j]) ** 2:
                ra.append(2.0 * delta[j])
                rb.append(-(cfg.gamma / 2.0) * (d2[j] - (cfg.safe_distance + extra[j]) ** 2))
    return np.asarray(ra, np.float64).reshape(len(ra), n), np.asarray(rb, np.float64)


def filter_command(cfg: CBFConfig, pos, u_ref, nbr_pos, margin=None) -> np.ndarray:
    """The filtered command ``[n]`` of one agent: own position ``pos [n]`` and command
    ``u_ref [n]``, the neighbours' positions ``nbr_pos [J, n]`` (or their stopping points and
    its own, docs/deploy.md §4), ``margin [J]`` as in ``rows``. ``|u| <= v_max``.

    [choice] Where the widened distances leave no feasible command (a crowd around a
    neighbour heard only from an old message), the margins give way: the projection is
    solved again with the unwidened rows, the batched filter's, so that the least-violation
    fallback never trades a real neighbour's row against a widened one (docs/deploy.md §2)."""
    pos = np.asarray(pos, np.float64)
    u = np.asarray(u_ref, np.float64)
    nbr = np.asarray(nbr_pos, np.float64).reshape(-1, len(pos))
    a, b = rows(cfg, pos, nbr, margin)
    if len(b):
        got, ok = project(u, a, b, cfg.v_max, cfg.tol)
        if not ok and margin is not None and np.any(np.asarray(margin) > 0):
            a, b = rows(cfg, pos, nbr)
            got = project(u, a, b, cfg.v_max, cfg.tol)[0] if len(b) else u
        u = got
    speed = float(np.sqrt((u * u).sum()))
    return u * (cfg.v_max / max(speed, cfg.v_max))


def _feasible(cand: np.ndarray, a: np.ndarray, b: np.ndarray, v_max: float, tol: float):
    """``(feasible [T], violation [T])`` of candidates ``cand [T, n]``."""
    lhs = cand @ a.T  # [T, C]
    slack = tol * (1.0 + np.abs(b) + v_max * np.sqrt((a * a).sum(-1)))  # [C]
    short = np.maximum(b[None] - lhs, 0.0)
    speed2 = (cand * cand).sum(-1)
    ok = (short <= slack[None]).all(-1) & (speed2 <= v_max * v_max * (1.0 + 1e-9))
    return ok, short.sum(-1) + np.maximum(np.sqrt(speed2) - v_max, 0.0)


def _affine(u: np.ndarray, a: np.ndarray, b: np.ndarray, s: tuple[int, ...]):
    """For the rows ``s`` taken as equalities: ``(w, c, valid)``, the projection of ``u`` onto
    ``{a_s^T x = b_s}``, that set's point nearest the origin, and whether the rows are
    independent (``cbf._affine``'s tests)."""
    if not s:
        return u, np.zeros_like(u), True
    A, bs = a[list(s)], b[list(s)]  # [k, n], [k]
    G = A @ A.T
    d = np.diag(G)
    if len(s) == 1:
        valid = d[0] > _TINY
    else:  # k = 2: both rows non-zero; k = 3: the product of the diagonal
        big = (d > _TINY).all() if len(s) == 2 else np.prod(d) > _TINY
        valid = bool(np.linalg.det(G) > 1e-12 * np.prod(d) and big)
    if not valid:
        return u, np.zeros_like(u), False
    lam = np.linalg.solve(G, bs - A @ u)
    mu = np.linalg.solve(G, bs)
    return u + A.T @ lam, A.T @ mu, True


def project(u_ref: np.ndarray, a: np.ndarray, b: np.ndarray, v_max: float,
            tol: float) -> tuple[np.ndarray, bool]:  # fmt: skip
    """Exact projection of ``u_ref [n]`` onto ``{u : a u >= b, |u|_2 <= v_max}`` (``a [C, n]``,
    ``b [C]``): ``(u, feasible)``, ``cbf.project`` for one agent."""
    viol = b - a @ u_ref > 0  # [C] rows violated by u_ref
    cands, valid = [u_ref], [bool(_feasible(u_ref[None], a, b, v_max, tol)[0][0])]
    for c in range(len(b)):  # the one-row projections of the violated rows
        w, _, ok = _affine(u_ref, a, b, (c,))
        cands.append(w)
        valid.append(ok and bool(viol[c]))
    speed = float(np.sqrt(u_ref @ u_ref))
    cands.append(u_ref * (v_max / max(speed, v_max)))
    valid.append(speed > v_max)
    u = _cheapest(np.asarray(cands), np.asarray(valid), u_ref, a, b, v_max, tol)
    if u is not None:
        return u, True
    return _enumerate(u_ref, a, b, v_max, tol)


def _cheapest(cand, valid, u_ref, a, b, v_max, tol) -> np.ndarray | None:
    """The feasible valid candidate nearest ``u_ref`` (the first of equals), or None."""
    ok = _feasible(cand, a, b, v_max, tol)[0] & valid
    if not ok.any():
        return None
    cost = np.where(ok, ((cand - u_ref) ** 2).sum(-1), np.inf)
    return cand[int(np.argmin(cost))]


def _enumerate(u_ref, a, b, v_max, tol) -> tuple[np.ndarray, bool]:
    """``project`` by enumerating the KKT candidates (``cbf._enumerate``): linear active sets
    that contain a violated row (rows sorted violated-first), then the sets of fewer than
    ``n`` rows with the ball active."""
    n, C = len(u_ref), len(b)
    violated = b - a @ u_ref > 0
    order = np.argsort(~violated, kind="stable")
    a, b, violated = a[order], b[order], violated[order]
    V = int(violated.sum())
    cands, valids = [], []
    for k in range(n + 1):
        for s in itertools.combinations(range(C), k):
            if k and s[0] >= V:
                continue
            w, _, ok = _affine(u_ref, a, b, s)
            cands.append(w)
            valids.append(ok and (k == 0 or bool(violated[list(s)].any())))
    v2 = v_max * v_max
    for k in range(n):
        for s in itertools.combinations(range(C), k):
            w, c, ok = _affine(u_ref, a, b, s)
            z = w - c
            zz, cc = float(z @ z), float(c @ c)
            ok = ok and cc <= v2 and zz > _TINY
            scale = math.sqrt(max(v2 - cc, 0.0)) / math.sqrt(max(zz, _TINY))
            cands.append(c + scale * z)
            valids.append(ok)
    cand, valid = np.asarray(cands), np.asarray(valids)
    u = _cheapest(cand, valid, u_ref, a, b, v_max, tol)
    if u is not None:
        return u, True
    _, viol = _feasible(cand, a, b, v_max, tol)
    return cand[int(np.argmin(np.where(valid, viol, np.inf)))], False
