"""The reward terms of docs/semantics.md §2 (paper §III.A, Eq. 2: rw_i = rw_id + rw_im + ...),
as a pure function of one step's transition. Every term is ``[B, N]`` and returned separately.

Disabled agents (and agents of no term) receive 0 for every term.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

from lgtc.env.config import RewardConfig

#: Demand below this is treated as satisfied (for the completion and coverage tests only;
#: quantities themselves are never rounded, so conservation stays exact).
SATISFIED_TOL = 1e-6

TERMS = ("rw_id", "rw_im", "rw_is", "rw_rc", "rw_ij", "rw_s", "rw_g", "rw_b")


class ClosePairs(NamedTuple):
    """The ordered pairs ``(i, j)``, ``i != j``, of active agents closer than ``eps`` (both
    orders), as flat lists: ``b, i, j [P]`` long and the distance ``d [P]`` (the 'sparse'
    form of ``Transition.pair_dist``: what the collision penalty reads of ``[B, N, N]``)."""

    b: torch.Tensor
    i: torch.Tensor
    j: torch.Tensor
    d: torch.Tensor

    @staticmethod
    def of(pair_dist: torch.Tensor, active: torch.Tensor, eps: float) -> ClosePairs:
        """From the distances ``[B, N, N]`` and the ``active [B, N]`` agents (on the CPU by
        the one-pass kernel ``_kernels.close_pairs``: the same lists; docs/design.md, "Swarm
        scale")."""
        kernel = pair_dist.device.type == "cpu" and not pair_dist.requires_grad
        kernel = kernel and pair_dist.dim() == 3 and pair_dist.shape[1] == pair_dist.shape[2]
        if kernel and pair_dist.dtype in (torch.float32, torch.float64):
            from lgtc.env._kernels import close_pairs  # numba: loaded on first use

            d = pair_dist.detach().contiguous().numpy()
            act = active.detach().expand(d.shape[:2]).contiguous().numpy()
            out = close_pairs(d, d.dtype.type(eps), act)
            return ClosePairs(*(torch.from_numpy(x) for x in out))
        b, i, j = (pair_dist < eps).nonzero(as_tuple=True)
        keep = (i != j) & active[b, i] & active[b, j]
        b, i, j = b[keep], i[keep], j[keep]
        return ClosePairs(b, i, j, pair_dist[b, i, j])

    @staticmethod
    def near(pos: torch.Tensor, active: torch.Tensor, eps: float) -> ClosePairs:
        """``of(pairwise_dist(pos, pos), active, eps)`` without the ``[B, N, N]`` distances:
        the same lists in the same order, on a grid of cells (``_kernels.grid_close_pairs``)
        for CPU float ``pos [B, N, 2]`` where ``pairwise_dist`` takes its kernel
        (``graph.grid_applies``'s conditions but the cap and the size), a finite ``eps``."""
        from lgtc.env._kernels import grid_close_pairs  # numba: loaded on first use

        p = pos.detach().numpy()
        act = active.detach().to(torch.bool).contiguous().numpy()
        out = grid_close_pairs(p, p.dtype.type(eps), act)
        return ClosePairs(*(torch.from_numpy(x) for x in out))


@dataclass(frozen=True)
class Transition:
    """What the reward needs from one step. Shapes: B envs, N agents, M consumers, K kinds."""

    pos_prev: torch.Tensor  # [B, N, n] positions before the step
    pos: torch.Tensor  # [B, N, n] positions after the step
    overshoot: torch.Tensor  # [B, N] distance the command pushed past the boundary
    outstanding_prev: torch.Tensor  # [B, M, K] outstanding demand de(t-1)
    outstanding: torch.Tensor  # [B, M, K] outstanding demand de(t)
    demand0: torch.Tensor  # [B, M, K] initial demand de0 (the 'squared' rw_g's scale)
    required: torch.Tensor  # [B, M] bool, consumer had outstanding demand to serve this step
    at: torch.Tensor  # [B, N, M] active agent inside m's area after motion, or [B, N] m (-1: none)
    released_inst: torch.Tensor  # [B, N, M, K] instantaneous quantities released
    delivered_pers: torch.Tensor  # [B, N, M, K] persistent quantities being delivered
    delivered_pers_prev: torch.Tensor  # [B, N] persistent quantity each agent delivered at t-1
    completed: torch.Tensor  # [B, M, K] bool, instantaneous demand fully met on this step
    contributed: torch.Tensor  # [B, N, M, K] bool, agent ever released to that demand
    target_pos: torch.Tensor  # [B, N, n] position of the assigned consumer d_{a_i}
    target_radius: torch.Tensor  # [B, N] radius R_{a_i}
    has_target: torch.Tensor  # [B, N] bool, the agent has an assignment
    pair_dist: torch.Tensor | ClosePairs  # [B, N, N] distances between agents after the step
    active: torch.Tensor  # [B, N] bool

    @property
    def consumer(self) -> torch.Tensor | None:
        """``[B, N]`` long, the consumer each agent is at (-1: none), when ``at`` has that form
        and ``released_inst`` / ``delivered_pers`` hold each agent's quantities at it,
        ``[B, N, K]`` (the env's 'sparse' delivery); None: they are ``[B, N, M, K]``."""
        return self.at if self.at.dim() == 2 else None

    def _at_consumers(self, agents: torch.Tensor) -> torch.Tensor:
        """``[B, M]`` bool: some of the ``agents [B, N]`` (bool) is at consumer m ('sparse')."""
        assert self.consumer is not None
        out = torch.zeros(self.required.shape, dtype=torch.bool, device=agents.device)
        b, i = (agents & (self.consumer >= 0)).nonzero(as_tuple=True)
        out[b, self.consumer[b, i]] = True
        return out

    def per_agent(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, N]``: an agent's quantity ``x`` summed over consumers and kinds."""
        return x.sum((2, 3)) if self.consumer is None else x.sum(-1)

    def covered(self) -> torch.Tensor:
        """``[B, M]`` bool: some agent releases or delivers at consumer m on this step."""
        releasing = (self.released_inst + self.delivered_pers).sum(-1) > 0  # [B, N(, M)]
        return releasing.any(dim=1) if self.consumer is None else self._at_consumers(releasing)

    def present(self) -> torch.Tensor:
        """``[B, M]`` bool: some active agent is inside consumer m's area after the motion."""
        if self.consumer is None:
            return self.at.bool().any(dim=1)
        return self._at_consumers(torch.ones_like(self.consumer, dtype=torch.bool))

    def present_share(self) -> torch.Tensor:
        """``[B, N]``: ``1 / n_m`` for an active agent inside consumer m's area where m has
        outstanding demand (``required``) and ``n_m`` active agents inside, else 0 (the
        'split_present' rw_s; the same values in either form of ``at``)."""
        dtype = self.pos.dtype
        if self.consumer is None:
            at = self.at.to(dtype)  # [B, N, M] one-hot
            w = self.required.to(dtype) / at.sum(1).clamp_min(1.0)  # [B, M]
            return (at * w.unsqueeze(1)).sum(-1)
        c = self.consumer
        inside = c >= 0
        idx = c.clamp_min(0)
        n = torch.zeros(self.required.shape, dtype=dtype, device=c.device)
        n.scatter_add_(1, idx, inside.to(dtype))  # [B, M] agents inside
        w = self.required.to(dtype) / n.clamp_min(1.0)
        return torch.where(inside, w.gather(1, idx), torch.zeros((), dtype=dtype))

    def completions(self) -> torch.Tensor:
        """``[B, N]`` long: the instantaneous demands completed on this step that each agent
        contributed to: ``sum_{(m, k) completed} contributed[:, :, m, k]``; in the 'sparse'
        step read at the few completed demands only (not the whole ``[B, N, M, K]``; the same
        counts, docs/design.md, "Swarm scale")."""
        if self.consumer is None:  # (the dense step: no host synchronization)
            return (self.contributed & self.completed.unsqueeze(1)).sum(dim=(2, 3))
        out = torch.zeros(self.active.shape, dtype=torch.long, device=self.active.device)
        if not bool(self.completed.any()):
            return out
        b, m, k = self.completed.nonzero(as_tuple=True)
        return out.index_add_(0, b, self.contributed[b, :, m, k].long())


def reward_terms(tr: Transition, g: RewardConfig, eps: float) -> dict[str, torch.Tensor]:
    """Each reward term ``[B, N]`` of docs/semantics.md §2 for one transition."""
    act = tr.active.to(tr.pos.dtype)  # [B, N]

    # rw_g: team-wide demand reduction sum_{l,m} (de_ml(t-1) - de_ml(t)).
    if g.global_share == "team" and g.global_shape == "squared":
        # (de(t-1)^2 - de(t)^2) / de0: telescopes to de0 once met; the max guards a demand
        # held at 0 before it appears (lgtc.env.events) and a zero de0.
        scale = torch.maximum(tr.demand0, torch.maximum(tr.outstanding_prev, tr.outstanding))
        diff = tr.outstanding_prev.square() - tr.outstanding.square()  # [B, M, K]
        reduction = torch.where(scale > 0, diff / scale.clamp_min(1e-12), 0.0).sum((1, 2))
        rw_g = g.g_global * reduction.unsqueeze(1) * act
    elif g.global_share == "team":
        reduction = (tr.outstanding_prev - tr.outstanding).sum(dim=(1, 2))  # [B]
        rw_g = g.g_global * reduction.unsqueeze(1) * act
    else:  # agent i's part: its release plus the change of its persistent delivery
        own = tr.per_agent(tr.released_inst) + tr.per_agent(tr.delivered_pers)
        rw_g = g.g_global * (own - tr.delivered_pers_prev) * act

    # rw_s: every consumer with outstanding demand has at least one agent releasing at it.
    if g.sync_rule == "share_present":  # the share of consumers fine: need nothing, or an agent
        fine = tr.present() | ~tr.required  # [B, M]
        rw_s = g.g_sync * fine.to(act.dtype).mean(-1, keepdim=True) * act
    elif g.sync_rule == "split_present":  # each held consumer's g_sync, split among its agents
        rw_s = g.g_sync * tr.present_share() * act
    else:
        all_cov = (tr.covered() | ~tr.required).all(-1) & tr.required.any(-1)  # [B]
        rw_s = g.g_sync * all_cov.to(act.dtype).unsqueeze(1) * act

    # rw_ij: -g (e^2 - |p_i - p_j|^2) for each other active agent closer than e (the paper:
    # e = eps; RewardConfig.collision_margin widens it).
    rw_ij = -g.g_collision * _collision_penalty(tr, penalty_reach(g, eps))

    # rw_im: proportional to the instantaneous quantity released this step.
    rw_im = g.g_release * tr.per_agent(tr.released_inst)

    # rw_rc: each contributor to an instantaneous demand completed on this step.
    rw_rc = g.g_complete * tr.completions().to(act.dtype) * act

    # rw_is: fixed bonus while satisfying a persistent demand.
    rw_is = g.g_persist * (tr.per_agent(tr.delivered_pers) > 0).to(act.dtype)

    # rw_id: progress towards the assigned consumer outside R_{a_i}; gamma_id inside.
    d_prev = (tr.pos_prev - tr.target_pos).pow(2).sum(-1)
    d_now = (tr.pos - tr.target_pos).pow(2).sum(-1)
    inside = d_now.sqrt() <= tr.target_radius
    rw_id = torch.where(
        inside, torch.full_like(d_now, g.g_assign_inside), g.g_assign * (d_prev - d_now)
    )
    rw_id = rw_id * (tr.has_target & tr.active).to(act.dtype)

    # rw_b: penalty for pushing against the arena boundary.
    rw_b = -g.g_boundary * tr.overshoot * act

    return {
        "rw_id": rw_id,
        "rw_im": rw_im,
        "rw_is": rw_is,
        "rw_rc": rw_rc,
        "rw_ij": rw_ij,
        "rw_s": rw_s,
        "rw_g": rw_g,
        "rw_b": rw_b,
    }


def penalty_reach(g: RewardConfig, eps: float) -> float:
    """The distance under which rw_ij penalizes a pair: ``eps (1 + collision_margin)``
    (``eps`` itself, exactly, at the default margin 0: ``eps * 1.0``)."""
    return eps * (1.0 + g.collision_margin)


def _collision_penalty(tr: Transition, eps: float) -> torch.Tensor:
    """``[B, N]``: ``sum_j (eps^2 - |p_i - p_j|^2)`` over the other active agents closer than
    ``eps``, from the ``[B, N, N]`` distances or their ``ClosePairs``."""
    if isinstance(tr.pair_dist, ClosePairs):
        c = tr.pair_dist
        pen = (eps**2 - c.d**2).clamp_min(0.0)
        out = torch.zeros(tr.active.shape, dtype=tr.pos.dtype, device=tr.pos.device)
        return out.index_put_((c.b, c.i), pen, accumulate=True)
    N = tr.pos.shape[1]
    both = tr.active.unsqueeze(2) & tr.active.unsqueeze(1)
    eye = torch.eye(N, dtype=torch.bool, device=tr.pos.device)
    close = (tr.pair_dist < eps) & both & ~eye
    pen = (eps**2 - tr.pair_dist**2).clamp_min(0.0) * close
    return pen.sum(-1)
