"""Decentralized CBF safety filter for single integrators (paper §V, docs/semantics.md §7
"Deployment").

Agent ``i`` minimally corrects its own velocity command:

    min_u |u - u_ref_i|^2   s.t.   2 (p_i - p_j)^T u >= -(gamma / 2) h_ij   for j in N_i,
                                   lo_i <= u <= hi_i   (arena walls),   |u|_2 <= v_max,

with ``h_ij = |p_i - p_j|^2 - d_s^2``. This is the usual decentralized split of the pairwise
condition ``2 (p_i - p_j)^T (u_i - u_j) >= -gamma h_ij``: each agent takes half, *assuming
its neighbour does the same* (both run the filter). Adding the two halves gives the pairwise
condition, hence ``h_ij(t + dt) >= (1 - gamma dt) h_ij(t)`` in discrete time
(``lgtc.control.common``). Pairs farther apart than ``pruning_radius`` satisfy their
constraint for every admissible command, so only neighbours closer than that matter; the
config requires ``comm_radius`` to cover that radius, so dropping non-neighbours is exact.

Velocity-tracking robots (``stopping_point``; docs/deploy.md §4). A quadrotor does not move
at its set-point: its velocity loop tracks it, ``v' = (u - v) / tau`` to first order
(``tau = 1 / k_v``), and the filter above, fed positions, lets lagging robots touch. The
stopping point ``z = p + tau v`` (where the robot comes to rest if ``u`` drops to 0) obeys
``z' = v + tau v' = u``: a single integrator, exactly, also over a tick with ``u`` held (the
closed form ``p+ = p + dt u + tau (1 - a)(v - u)``, ``v+ = u + a (v - u)``, ``a = e^(-dt/tau)``
gives ``z+ = z + dt u``). So the filter applied to ``z`` with a distance ``D`` keeps
``|z_i - z_j| >= D`` at every tick. The positions follow: ``tau p' + p = z`` makes ``p(t)``
a weighted average of ``p(0)`` and the past ``z(s)``, so a convex set that holds every
``z`` holds ``p`` (from rest, ``p(0) = z(0)``): the arena box exactly, and ``|p_i - p_j| >= D``
whenever the pair's ``z_i - z_j`` stays on one side of a line through the origin (a head-on
encounter). A pair that turns around each other can cut inside (the average of points
outside a disk can lie in it), and the real vehicle's tilt limit and attitude loop bend the
first-order model; the runtime adds a margin ``D = d_s + delta`` for both, measured.

Information: agent ``i`` uses its own position and command, and its neighbours' positions
(row ``i`` of the graph) -- nothing else. Its result does not depend on any other agent's data
(tested bit-for-bit: every operation is elementwise per agent, no reduction across agents).

Solver: each per-agent problem is the Euclidean projection of ``u_ref_i`` onto a convex set
in ``n <= 3`` dimensions (half-spaces and one ball). It is solved *exactly* by enumerating
the KKT candidates: for every set ``S`` of at most ``n`` linear constraints taken as equalities
(linearly independent), the projection of ``u_ref`` onto their affine set ``L_S``; and for
every ``|S| <= n - 1`` with the ball active, the nearest point of the sphere ``L_S ∩ {|u| =
v_max}`` (``c + sqrt(v^2 - |c|^2) (w - c) / |w - c|``, ``c`` the point of ``L_S`` nearest the
origin, ``w`` the projection of ``u_ref``). The optimum satisfies KKT with some such active
set, so it is one of the candidates; every feasible candidate costs at least the optimum; so
the cheapest feasible candidate *is* the optimum (up to rounding; feasibility is checked to
a relative ``tol``). ``u_ref`` itself is candidate 0 and is returned bit-identical when it is
feasible. If no candidate is feasible (a pair already far inside ``d_s``, coincident agents)
the candidate of least total constraint violation is returned; ``CBFFilter.solve`` reports it.

Two exact reductions keep it cheap: (1) if ``u_ref`` violates a constraint and its projection
onto that constraint is feasible, that is the optimum (most agents stop here); (2) a linear
active set at the optimum contains a row violated by ``u_ref``, so only those sets are built.
Cost per remaining agent: ``O(V C^2)`` in 2-D (``C`` constraints, ``V`` violated by
``u_ref``), ``O(V C^3)`` in 3-D; a dense crowd (C ~ 30) costs tens of ms per call for
hundreds of agents on a CPU.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import torch

from lgtc.control.cbf_config import CBFConfig
from lgtc.env.core import Policy, ResourceEnv
from lgtc.env.graph import GRID_MIN_AGENTS, Neighbors, pairwise_dist
from lgtc.env.obs import Obs
from lgtc.env.rewards import ClosePairs

_TINY = 1e-18


@dataclass(frozen=True)
class CBFResult:
    """Output of ``CBFFilter.solve``."""

    u: torch.Tensor
    """[B, N, n] filtered commands (zero for inactive agents)."""
    feasible: torch.Tensor
    """[B, N] bool: the agent's QP was feasible (False: least-violation fallback used)."""
    n_constraints: torch.Tensor
    """[B, N] long: number of constraints that could be active (neighbours + walls)."""


def _dot(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Sum over the last dim, written out so every entry is computed alone (bit-stable)."""
    out = x[..., 0] * y[..., 0]
    for k in range(1, x.shape[-1]):
        out = out + x[..., k] * y[..., k]
    return out


@lru_cache(maxsize=1024)
def _subsets(c: int, k: int, first_below: int | None = None) -> torch.Tensor:
    """The ``k``-subsets of ``range(c)`` in lexicographic order, ``[T, k]`` long; only those
    whose first element is ``< first_below`` if given."""
    combos = [
        s
        for s in itertools.combinations(range(c), k)
        if first_below is None or (k > 0 and s[0] < first_below)
    ]
    return torch.tensor(combos, dtype=torch.long).reshape(len(combos), k)


def _affine(
    u_ref: torch.Tensor, a: torch.Tensor, b: torch.Tensor, idx: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For every row subset ``idx [T, k]``: projection ``w`` of ``u_ref`` onto
    ``{a_s^T u = b_s}``, the point ``c`` of that set nearest the origin, and a validity mask
    (independent rows).

    ``u_ref [P, n]``, ``a [P, C, n]``, ``b [P, C]``; returns ``[P, T, n]``, ``[P, T, n]``, ``[P, T]``.
    """
    P = a.shape[0]
    k = idx.shape[1]
    if k == 0:
        return u_ref.unsqueeze(1), torch.zeros_like(u_ref).unsqueeze(1), u_ref.new_ones(P, 1) > 0
    idx = idx.to(a.device)
    A = a[:, idx]  # [P, T, k, n]
    bs = b[:, idx]  # [P, T, k]
    rw = bs - _dot(A, u_ref[:, None, None, :])  # residuals for w
    g = [[_dot(A[:, :, i], A[:, :, j]) for j in range(k)] for i in range(k)]
    if k == 1:
        det = g[0][0]
        valid = det > _TINY
        inv = [[1.0 / det.clamp_min(_TINY)]]
    elif k == 2:
        det = g[0][0] * g[1][1] - g[0][1] * g[1][0]
        valid = (det > 1e-12 * g[0][0] * g[1][1]) & (g[0][0] > _TINY) & (g[1][1] > _TINY)
        d = torch.where(valid, det, torch.ones_like(det))
        inv = [[g[1][1] / d, -g[0][1] / d], [-g[1][0] / d, g[0][0] / d]]
    else:  # k == 3: adjugate of the symmetric Gram matrix
        cof = [
            [
                g[(i + 1) % 3][(j + 1) % 3] * g[(i + 2) % 3][(j + 2) % 3]
                - g[(i + 1) % 3][(j + 2) % 3] * g[(i + 2) % 3][(j + 1) % 3]
                for j in range(3)
            ]
            for i in range(3)
        ]
        det = g[0][0] * cof[0][0] + g[0][1] * cof[0][1] + g[0][2] * cof[0][2]
        scale = g[0][0] * g[1][1] * g[2][2]
        valid = (det > 1e-12 * scale) & (scale > _TINY)
        d = torch.where(valid, det, torch.ones_like(det))
        inv = [[cof[j][i] / d for j in range(3)] for i in range(3)]
    lam = [sum(inv[i][j] * rw[..., j] for j in range(k)) for i in range(k)]
    mu = [sum(inv[i][j] * bs[..., j] for j in range(k)) for i in range(k)]
    w = u_ref.unsqueeze(1) + sum(lam[i].unsqueeze(-1) * A[:, :, i] for i in range(k))
    c = sum(mu[i].unsqueeze(-1) * A[:, :, i] for i in range(k))
    return w, c, valid


def _feasible(
    cand: torch.Tensor, a: torch.Tensor, b: torch.Tensor, v_max: float, tol: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Feasibility ``[P, T]`` of candidates ``cand [P, T, n]``, their total violation
    ``[P, T]`` and squared speed ``[P, T]``."""
    lhs = _dot(cand.unsqueeze(2), a.unsqueeze(1))  # [P, T, C]
    slack = tol * (1.0 + b.abs() + v_max * _dot(a, a).sqrt())  # [P, C]
    short = (b.unsqueeze(1) - lhs).clamp_min(0.0)  # constraint violation
    speed2 = _dot(cand, cand)
    ok = (short <= slack.unsqueeze(1)).all(-1) & (speed2 <= v_max * v_max * (1.0 + 1e-9))
    viol = short.sum(-1) + (speed2.sqrt() - v_max).clamp_min(0.0)
    return ok, viol, speed2


def project(
    u_ref: torch.Tensor, a: torch.Tensor, b: torch.Tensor, v_max: float, tol: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact projection of ``u_ref[P, n]`` onto ``K = {u : a u >= b, |u|_2 <= v_max}``
    (``a [P, C, n]``, ``b [P, C]``; rows with ``a = 0, b < 0`` are padding).

    Returns ``(u [P, n], feasible [P])``; see the module docstring for the method. Shortcut
    (exact): if ``u_ref`` violates one constraint and its projection onto that constraint's
    boundary lies in ``K``, it is the projection onto ``K`` (``K`` lies in the constraint's
    half-space / ball, whose nearest point it is); only the other agents need the full
    enumeration of vertices.
    """
    n = u_ref.shape[-1]
    ok0, _, _ = _feasible(u_ref.unsqueeze(1), a, b, v_max, tol)
    w, _, valid = _affine(u_ref, a, b, _subsets(a.shape[1], 1))  # [P, C, n]
    valid = valid & (b - _dot(a, u_ref.unsqueeze(1)) > 0)  # rows violated by u_ref
    speed = _dot(u_ref, u_ref).sqrt()
    radial = (u_ref * (v_max / speed.clamp_min(v_max)).unsqueeze(-1)).unsqueeze(1)
    cand = torch.cat([u_ref.unsqueeze(1), w, radial], dim=1)  # [P, 1 + C + 1, n]
    valid = torch.cat([ok0, valid, (speed > v_max).unsqueeze(1)], dim=1)
    ok, _, _ = _feasible(cand, a, b, v_max, tol)
    ok = ok & valid
    diff = cand - u_ref.unsqueeze(1)
    best = _dot(diff, diff).masked_fill(~ok, float("inf")).argmin(dim=1)
    u = cand.gather(1, best[:, None, None].expand(-1, 1, n)).squeeze(1)
    done = ok.any(dim=1)
    feasible = done.clone()
    rest = (~done).nonzero().squeeze(-1)
    if rest.numel():
        u[rest], feasible[rest] = _enumerate(u_ref[rest], a[rest], b[rest], v_max, tol)
    return u, feasible


def _enumerate(
    u_ref: torch.Tensor, a: torch.Tensor, b: torch.Tensor, v_max: float, tol: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``project`` by enumerating the KKT candidates.

    Linear active sets ``S`` (ball inactive) need a row violated by ``u_ref``: at the optimum
    ``x* = u_ref + sum_S lam_s a_s`` with ``lam >= 0`` and ``a_s^T x* = b_s``, so
    ``sum_S lam_s (a_s^T u_ref - b_s) = -|x* - u_ref|^2 < 0``. Each agent's rows are sorted
    violated-first and only subsets starting with a violated row are built (those of other
    agents' extra subsets are marked invalid, so results stay per-agent); sets with the ball
    active are all enumerated.
    """
    n, C = u_ref.shape[-1], a.shape[1]
    violated = b - _dot(a, u_ref.unsqueeze(1)) > 0  # [P, C]
    order = (~violated).to(torch.int8).sort(dim=1, stable=True).indices
    a = a.gather(1, order.unsqueeze(-1).expand(-1, -1, n))
    b, violated = b.gather(1, order), violated.gather(1, order)
    V = int(violated.sum(1).max()) if violated.numel() else 0
    cands, valids = [], []
    for k in range(n + 1):
        idx = _subsets(C, k, V if k else None)
        w, _, valid = _affine(u_ref, a, b, idx)
        if k:
            valid = valid & violated[:, idx.to(a.device)].any(-1)
        cands.append(w)
        valids.append(valid)
    v2 = v_max * v_max
    for k in range(n):  # the ball active together with k < n linear rows
        w, c, valid = _affine(u_ref, a, b, _subsets(C, k))
        z = w - c
        zz, cc = _dot(z, z), _dot(c, c)
        ok = valid & (cc <= v2) & (zz > _TINY)
        s = ((v2 - cc).clamp_min(0.0).sqrt() / zz.clamp_min(_TINY).sqrt()).unsqueeze(-1)
        cands.append(c + s * z)
        valids.append(ok)
    cand = torch.cat(cands, dim=1)  # [P, T, n]
    valid = torch.cat(valids, dim=1)  # [P, T]
    ok, viol, _ = _feasible(cand, a, b, v_max, tol)
    feasible = valid & ok
    diff = cand - u_ref.unsqueeze(1)
    cost = _dot(diff, diff).masked_fill(~feasible, float("inf"))
    best = cost.argmin(dim=1)  # first minimum: u_ref (index 0) when it is feasible
    any_ok = feasible.any(dim=1)
    viol = viol.masked_fill(~valid, float("inf"))
    best = torch.where(any_ok, best, viol.argmin(dim=1))
    u = cand.gather(1, best[:, None, None].expand(-1, 1, n)).squeeze(1)
    return u, any_ok


class CBFFilter:
    """Decentralized CBF filter, vectorized over ``[B, N]`` (no loop over agents).

    ``filter(pos, u_ref, graph, active)``: ``pos``, ``u_ref`` ``[B, N, n]``; ``graph``
    ``[B, N, N]`` (the support ``S`` or an adjacency: entry ``(i, j) != 0`` makes ``j`` a
    neighbour of ``i``) or its neighbour lists (``graph.Neighbors`` ``[B, N, k]``: the listed
    ``j`` with a non-zero weight; the same rows in the same order, so the same commands bit
    for bit, in O(N k) instead of O(N^2)); ``active`` ``[B, N]`` bool or None (all active).
    Returns ``u [B, N, n]`` in ``u_ref``'s dtype, zero for inactive agents, ``|u|_2 <= v_max``.
    """

    def __init__(self, cfg: CBFConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else CBFConfig()
        if not isinstance(self.cfg, CBFConfig):
            raise ValueError(f"cfg={self.cfg!r} is invalid: accepted values are a CBFConfig")

    def filter(
        self,
        pos: torch.Tensor,
        u_ref: torch.Tensor,
        graph: torch.Tensor | Neighbors,
        active: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Filtered commands ``[B, N, n]``; see the class docstring."""
        return self.solve(pos, u_ref, graph, active).u

    def filter_obs(self, obs: Obs, u_ref: torch.Tensor, neighbor_cap: int | None) -> torch.Tensor:
        """``filter`` with the positions and activity of ``obs`` and, as a robot's filter
        hears them, every active agent in range as a neighbour. ``neighbor_cap``: the env's
        ``comm_max_neighbors``. None: the observation's graph is every agent within
        ``comm_radius`` (which covers the pruning radius), used as it is (its lists, else its
        ``S``). Else the graph may leave out agents that constrain the filter, so the filter
        builds its own lists of every active agent within the pruning radius
        (``radius_lists``); with a graph that covers them the commands are the same bit for
        bit (the rows the filter keeps are the same)."""
        if neighbor_cap is None:
            graph = obs.neighbors if obs.neighbors is not None else obs.S
        else:
            graph = radius_lists(obs.agent_pos, obs.active, self.cfg.pruning_radius * (1 + 1e-6))
        return self.filter(obs.agent_pos, u_ref, graph, obs.active)

    def _check(
        self,
        pos: torch.Tensor,
        u_ref: torch.Tensor,
        graph: torch.Tensor | Neighbors,
        active: torch.Tensor,
    ) -> None:
        if pos.dim() != 3 or pos.shape[-1] not in (2, 3):
            raise ValueError(f"pos has shape {tuple(pos.shape)}: expected [B, N, n], n in (2, 3)")
        B, N, n = pos.shape
        if tuple(u_ref.shape) != (B, N, n):
            raise ValueError(f"u_ref has shape {tuple(u_ref.shape)}: expected {(B, N, n)}")
        if isinstance(graph, Neighbors):
            if graph.idx.dim() != 3 or tuple(graph.idx.shape[:2]) != (B, N):
                raise ValueError(
                    f"graph's neighbour lists have shape {tuple(graph.idx.shape)}: "
                    f"expected {(B, N)} + (k,)"
                )
        elif tuple(graph.shape) != (B, N, N):
            raise ValueError(f"graph has shape {tuple(graph.shape)}: expected {(B, N, N)}")
        if tuple(active.shape) != (B, N):
            raise ValueError(f"active has shape {tuple(active.shape)}: expected {(B, N)}")
        if not (torch.isfinite(pos).all() and torch.isfinite(u_ref).all()):
            raise ValueError("pos and u_ref must be finite")

    def solve(
        self,
        pos: torch.Tensor,
        u_ref: torch.Tensor,
        graph: torch.Tensor | Neighbors,
        active: torch.Tensor | None = None,
    ) -> CBFResult:
        """Like ``filter``, also reporting feasibility and constraint counts."""
        c = self.cfg
        if active is None:
            active = torch.ones(pos.shape[:2], dtype=torch.bool, device=pos.device)
        self._check(pos, u_ref, graph, active)
        B, N, n = pos.shape
        f64 = {"dtype": torch.float64, "device": pos.device}
        p, ur = pos.to(**f64), u_ref.to(**f64)
        act = active.bool()

        # Neighbour rows: a = 2 (p_i - p_j), b = -(gamma / 2) h_ij.
        delta, nbr = _neighbour_pairs(p, graph, act)  # [B, N, N or k, n], [B, N, N or k]
        d2 = _dot(delta, delta)
        nbr = nbr & (d2 < c.pruning_radius**2)
        a_rows = [2.0 * delta]
        b_rows = [-(c.gamma / 2.0) * (d2 - c.safe_distance**2)]
        rel = [nbr]
        key = [d2]
        if c.arena is not None:  # walls: u_k >= lo_k and -u_k >= -hi_k, when tighter than v_max
            lo, hi = (-c.arena - p) / c.dt, (c.arena - p) / c.dt
            e = torch.eye(n, **f64).expand(B, N, n, n)
            a_rows += [e, -e]
            b_rows += [lo, -hi]
            rel += [lo > -c.v_max, hi < c.v_max]
            key += [torch.full_like(lo, -1.0)] * 2
        a_all = torch.cat(a_rows, dim=2)  # [B, N, R, n]
        b_all = torch.cat(b_rows, dim=2)  # [B, N, R]
        rel_all = torch.cat(rel, dim=2) & act.unsqueeze(-1)
        key_all = torch.cat(key, dim=2).masked_fill(~rel_all, float("inf"))
        count = rel_all.sum(-1)  # [B, N]
        C = int(count.max().item()) if count.numel() else 0

        # Compact: the agent's relevant rows first (walls, then neighbours by distance).
        order = key_all.sort(dim=-1, stable=True).indices[..., :C]
        a = a_all.gather(2, order.unsqueeze(-1).expand(-1, -1, -1, n))
        b = b_all.gather(2, order)
        keep = rel_all.gather(2, order)
        a = a * keep.unsqueeze(-1)
        b = torch.where(keep, b, torch.full_like(b, -1.0))  # padding: 0 >= -1

        u = torch.zeros(B * N, n, **f64)
        feas = torch.ones(B * N, dtype=torch.bool, device=pos.device)
        flat = act.reshape(-1).nonzero().squeeze(-1)
        if flat.numel():
            af, bf, uf = a.reshape(B * N, C, n), b.reshape(B * N, C), ur.reshape(B * N, n)
            T = sum(len(_subsets(C, k)) if k else 1 for k in range(n + 1))
            step = max(1, c.max_chunk // max(1, T * max(C, 1)))
            for s in range(0, flat.numel(), step):
                ix = flat[s : s + step]
                uu, ok = project(uf[ix], af[ix], bf[ix], c.v_max, c.tol)
                u[ix], feas[ix] = uu, ok
        speed = _dot(u, u).sqrt().unsqueeze(-1)
        u = u * (c.v_max / speed.clamp_min(c.v_max))  # rounding-level only; 1.0 when inside
        return CBFResult(
            u=u.reshape(B, N, n).to(u_ref.dtype),
            feasible=feas.reshape(B, N),
            n_constraints=count,
        )


def radius_lists(pos: torch.Tensor, active: torch.Tensor, radius: float) -> Neighbors:
    """Every active ``j != i`` closer than ``radius`` to an active ``i``, in increasing ``j``,
    as ``Neighbors [B, N, k]`` (``k`` the largest degree, at least 1; padding ``j = i``,
    weight 0, unmasked): from the close pairs on a grid of cells for CPU float 2-D teams from
    ``GRID_MIN_AGENTS`` agents (O(N) memory), else from the dense distances."""
    B, N, n = pos.shape
    grid = pos.device.type == "cpu" and n == 2 and N >= GRID_MIN_AGENTS and not pos.requires_grad
    if grid and pos.dtype in (torch.float32, torch.float64):
        pairs = ClosePairs.near(pos.contiguous(), active, radius)
    else:
        pairs = ClosePairs.of(pairwise_dist(pos, pos), active.bool(), radius)
    row = pairs.b * N + pairs.i  # row-major: rows ascending, j ascending within a row
    deg = torch.bincount(row, minlength=B * N)
    k = max(1, int(deg.max())) if deg.numel() else 1
    slot = torch.arange(row.numel(), device=pos.device) - (deg.cumsum(0) - deg)[row]
    idx = torch.arange(N, device=pos.device).repeat(B).unsqueeze(1).repeat(1, k)  # [B N, k]
    mask = torch.zeros(B * N, k, dtype=torch.bool, device=pos.device)
    idx[row, slot], mask[row, slot] = pairs.j, True
    return Neighbors(idx.view(B, N, k), mask.to(pos.dtype).view(B, N, k), mask.view(B, N, k))


def _neighbour_pairs(
    p: torch.Tensor, graph: torch.Tensor | Neighbors, act: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(p_i - p_j [B, N, R, n], whether j is an active neighbour of i [B, N, R])`` over
    every ``j`` (``R = N``, dense ``graph``) or over the listed ones (``R = k``, in increasing
    ``j``: the dense rows' order)."""
    B, N, n = p.shape
    if isinstance(graph, Neighbors):
        off = (torch.arange(B, device=p.device) * N).view(B, 1, 1)
        flat = (graph.idx + off).reshape(-1)
        pj = p.reshape(B * N, n).index_select(0, flat).view(B, N, -1, n)
        on = act.reshape(-1).index_select(0, flat).view_as(graph.mask)
        return p.unsqueeze(2) - pj, graph.mask & (graph.w != 0) & on
    eye = torch.eye(N, dtype=torch.bool, device=p.device)
    return p.unsqueeze(2) - p.unsqueeze(1), (graph != 0) & act.unsqueeze(1) & ~eye


class SafePolicy:
    """Wrap any policy ``(env, obs) -> actions[B, N, n]`` with the decentralized CBF filter:
    each agent's command is filtered with the positions of every agent within the filter's
    pruning radius (``CBFFilter.filter_obs``: the agents a robot's radio hears, whatever
    neighbour cap the policy's graph has)."""

    def __init__(self, policy: Policy, cbf: CBFFilter) -> None:
        if not callable(policy):
            raise ValueError(f"policy={policy!r} is invalid: accepted values are callables")
        self.policy, self.cbf = policy, cbf

    def __call__(self, env: ResourceEnv, obs: Obs) -> torch.Tensor:
        return self.cbf.filter_obs(obs, self.policy(env, obs), env.cfg.comm_max_neighbors)


def stopping_point(pos, vel, tau: float):
    """``z = p + tau v``: where a robot whose velocity loop is the first-order lag
    ``v' = (u - v) / tau`` comes to rest if its set-point ``u`` drops to 0 now. Under that
    model ``z' = u`` exactly, also over a tick with ``u`` held (see "Velocity-tracking
    robots" in the module docstring), so this filter applied to ``z`` is the single-integrator
    filter again. Works on numpy arrays and tensors."""
    return pos + tau * vel
