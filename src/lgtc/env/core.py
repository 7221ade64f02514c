"""The batched multi-agent, multi-resource allocation environment (docs/semantics.md §1-3, paper
§II-III.A).

``B`` independent environments of ``N`` agents and ``M`` consumers are stepped together as
tensors; ``step`` has no Python loop over environments or agents.

State, per environment: agent positions ``p[B, N, n]``, supplies ``so[B, N, K]``, consumer
positions ``d[B, M, n]``, initial demand ``de0[B, M, K]``, the instantaneous demand still
open ``rem[B, M, K]`` (equal to ``de0`` on persistent kinds), radii ``R[B, M]``, the active
flags ``[B, N]`` and the optimal assignment ``a[B, N]`` of Eq. QP.

Outstanding demand ``de(t)``: ``rem`` on instantaneous kinds; on persistent kinds
``max(0, de0 - sum_{i at m} so_i)``, which rises again when agents leave.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import torch

from lgtc.env.config import PERSISTENT, EnvConfig
from lgtc.env.delivery import at_consumer, consumer_index, outstanding, received, release
from lgtc.env.events import (
    EVENT_STATE,
    alloc_events,
    apply_events,
    draw_events,
    hidden_consumers,
)
from lgtc.env.graph import grid_applies, pairwise_dist, support_lists, support_matrix
from lgtc.env.obs import Obs
from lgtc.env.rewards import (
    SATISFIED_TOL,
    TERMS,
    ClosePairs,
    Transition,
    penalty_reach,
    reward_terms,
)  # fmt: skip
from lgtc.env.scenario import Scene, sample_scene
from lgtc.env.targets import nearest_wanting
from lgtc.validation import resolve_device

#: ``ResourceEnv.delivery`` modes: how a step evaluates the delivery and the collisions.
DELIVERY_MODES = ("auto", "dense", "sparse")
#: 'auto' takes the per-agent ('sparse') form from this many agents (``benchmarks/scale.py``:
#: the dense form is faster below, where its [B, N, M, K] tensors are small).
SPARSE_DELIVERY_MIN_AGENTS = 256

#: A policy: ``(env, obs) -> actions [B, N, n]`` (the trained network, the expert, the
#: heuristic, a safety-filtered policy). The environment is passed for policies that use
#: more than the observation (the centralized expert) or track episode starts.
Policy = Callable[["ResourceEnv", Obs], torch.Tensor]


def radial_clip(u: torch.Tensor, v_max: float) -> torch.Tensor:
    """``u min(1, v_max / |u|_2)`` over the last axis (docs/semantics.md §1: the direction is
    kept). Where ``|u|_2`` overflows (an action of 1e20 in float32) it is computed from
    ``u / max_k |u_k|``, so such an action moves at ``v_max`` instead of not at all."""
    speed = u.norm(dim=-1, keepdim=True)
    out = u * (v_max / speed.clamp_min(v_max))
    big = ~torch.isfinite(speed)
    if big.any():
        s = u.abs().amax(dim=-1, keepdim=True)
        unit = u / s
        out = torch.where(big, unit * (v_max / unit.norm(dim=-1, keepdim=True)), out)
    return out


class ResourceEnv:
    """Batched environment. ``reset`` then ``step(actions[B, N, n])``; no auto-reset
    (call ``reset(env_index=i)`` or ``reset()`` when ``truncated``), as in VMAS.

    ``terminated`` is always False: the episode ends only by truncation at ``max_steps``.
    """

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        batch_size: int = 1,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
        **unknown: Any,
    ) -> None:
        if unknown:
            raise TypeError(f"ResourceEnv got unknown keyword arguments: {sorted(unknown)}")
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(
                f"batch_size={batch_size!r} is invalid: accepted values are integers >= 1"
            )
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(
                f"dtype={dtype!r} is invalid: accepted values are torch.float32, torch.float64"
            )
        self.cfg = cfg if cfg is not None else EnvConfig()
        # "auto": CUDA when available; the Eq. QP solver runs on the CPU (lgtc.assign)
        self.B, self.device, self.dtype = batch_size, resolve_device(device), dtype
        self.gen = torch.Generator()
        self.gen.manual_seed(0 if seed is None else seed)
        modes = torch.tensor(self.cfg.kind_modes, dtype=torch.long, device=self.device)
        self.kind_mode = modes  # [K]
        #: [K] bool: the persistent kinds (docs/semantics.md §1)
        self.persistent = modes == PERSISTENT
        self._pers = self.persistent.to(dtype)  # [K]
        self._inst = 1.0 - self._pers
        N = self.cfg.n_agents
        self._upper = torch.ones(N, N, dtype=torch.bool, device=self.device).triu(1)  # i < j
        #: how ``step`` evaluates the delivery and the collision penalty: 'dense' ([B, N, M, K]
        #: offers, [B, N, N] penalties), 'sparse' (each agent's consumer index and [B, N, K]
        #: quantities, the pairs closer than ``collision_eps``) or 'auto' (sparse from
        #: ``SPARSE_DELIVERY_MIN_AGENTS``). The same values (bit for bit where a quantity has at
        #: most two terms, else to rounding; tests/env/test_sparse_step.py), a choice of speed
        #: that is not in the config.
        self.delivery = "auto"
        self._alloc()
        self.reset(seed=seed)

    # ------------------------------------------------------------------ state
    def _alloc(self) -> None:
        c, B, f = self.cfg, self.B, {"device": self.device, "dtype": self.dtype}
        N, M, K, n = c.n_agents, c.n_consumers, c.n_kinds, c.dim
        self.pos = torch.zeros(B, N, n, **f)
        self.supply = torch.zeros(B, N, K, **f)
        self.supply0 = torch.zeros(B, N, K, **f)
        self.consumer_pos = torch.zeros(B, M, n, **f)
        self.demand0 = torch.zeros(B, M, K, **f)
        self.remaining = torch.zeros(B, M, K, **f)
        self.radius = torch.zeros(B, M, **f)
        self.active = torch.ones(B, N, dtype=torch.bool, device=self.device)
        self.contributed = torch.zeros(B, N, M, K, dtype=torch.bool, device=self.device)
        self.assignment = torch.zeros(B, N, dtype=torch.long, device=self.device)
        self.assign_optimal = torch.ones(B, dtype=torch.bool, device=self.device)
        self.assign_gap = torch.zeros(B, dtype=torch.float64, device=self.device)  # Eq. QP gap
        self.steps = torch.zeros(B, dtype=torch.long, device=self.device)
        self.outstanding = torch.zeros(B, M, K, **f)
        self.pers_met_sum = torch.zeros(B, **f)  # sum over steps of persistent demand met
        self.pers_delivered = torch.zeros(B, N, **f)  # persistent quantity each agent delivers
        self.collisions = torch.zeros(B, dtype=torch.long, device=self.device)
        self.drain_step = torch.full((B,), -1, dtype=torch.long, device=self.device)  # random
        self.drain_agent = torch.zeros(B, dtype=torch.long, device=self.device)
        alloc_events(self)  # mid-episode events (lgtc.env.events)

    def set_event_kinds(self, kinds: tuple[str, ...]) -> None:
        """Draw the events of the episodes that start from now on from ``kinds`` (a training
        curriculum, ``TrainConfig.late_event_kinds``); the episodes under way keep the events
        they drew. Checked as ``EnvConfig.event_kinds``, and only between tasks with events:
        the default task's random stream never changes."""
        if kinds == self.cfg.event_kinds:
            return
        if not kinds or not self.cfg.event_kinds:
            raise ValueError(
                f"event kinds {kinds!r} are invalid here: accepted values are non-empty tuples "
                f"of event kinds, on a task with events (event_kinds={self.cfg.event_kinds!r})"
            )
        self.cfg = replace(self.cfg, event_kinds=kinds)

    def reset(self, seed: int | None = None, env_index: int | None = None) -> Obs:
        """Reset all environments, or only ``env_index``; ``seed`` reseeds the generator first.

        Same seed, same episode: the scene depends only on the generator's state.
        """
        if seed is not None:
            self.gen.manual_seed(int(seed))
        if env_index is None:
            idx = torch.arange(self.B, device=self.device)
        else:
            if not isinstance(env_index, int) or not 0 <= env_index < self.B:
                raise ValueError(
                    f"env_index={env_index!r} is invalid: accepted values are None or an int in [0, {self.B})"
                )
            idx = torch.tensor([env_index], device=self.device)
        self._load(idx, sample_scene(self.cfg, len(idx), self.gen))
        return self.observe()

    def set_scene(self, scene: Scene, env_index: int | None = None) -> Obs:
        """Start an episode from a given scene (hand-built tests, scripted experiments).

        ``scene`` holds ``[b, ...]`` tensors for all ``B`` environments (``b = B``) or, with
        ``env_index``, for that one environment (``b = 1``).
        """
        idx = (
            torch.arange(self.B, device=self.device)
            if env_index is None
            else torch.tensor([env_index], device=self.device)
        )
        c = self.cfg
        want = {
            "agent_pos": (len(idx), c.n_agents, c.dim),
            "supply": (len(idx), c.n_agents, c.n_kinds),
            "consumer_pos": (len(idx), c.n_consumers, c.dim),
            "demand": (len(idx), c.n_consumers, c.n_kinds),
            "radius": (len(idx), c.n_consumers),
        }
        for name, shape in want.items():
            t = getattr(scene, name)
            if tuple(t.shape) != shape:
                raise ValueError(f"scene.{name} has shape {tuple(t.shape)}: expected {shape}")
            if not torch.isfinite(t).all() or (
                name != "agent_pos" and name != "consumer_pos" and (t < 0).any()
            ):
                raise ValueError(f"scene.{name} must be finite (and >= 0 for quantities and radii)")
        if (scene.agent_pos.abs() > 1).any() or (scene.consumer_pos.abs() > 1).any():
            raise ValueError("scene positions must lie in the arena Q = [-1, 1]^n")
        self._load(idx, scene)
        return self.observe()

    def _load(self, idx: torch.Tensor, sc: Scene) -> None:
        to = {"device": self.device, "dtype": self.dtype}
        self.pos[idx] = sc.agent_pos.to(**to)
        self.supply[idx] = sc.supply.to(**to)
        self.supply0[idx] = sc.supply.to(**to)
        self.consumer_pos[idx] = sc.consumer_pos.to(**to)
        self.demand0[idx] = sc.demand.to(**to)
        self.remaining[idx] = sc.demand.to(**to)
        self.radius[idx] = sc.radius.to(**to)
        self.active[idx] = True
        self.contributed[idx] = False
        self.steps[idx] = 0
        self.pers_met_sum[idx] = 0.0
        self.collisions[idx] = 0
        self._draw_drains(idx)
        draw_events(self, idx)
        self.refresh_outstanding(idx)
        self._reassign(idx)

    def reset_where(self, mask: torch.Tensor) -> Obs:
        """Reset the environments where ``mask[B]`` is True (e.g. the truncated ones)."""
        if mask.shape != (self.B,) or mask.dtype != torch.bool:
            raise ValueError(
                f"mask must be a bool tensor of shape ({self.B},), got {mask.dtype} {tuple(mask.shape)}"
            )
        idx = mask.nonzero().squeeze(-1)
        if idx.numel():
            self._load(idx, sample_scene(self.cfg, len(idx), self.gen))
        return self.observe()

    _STATE = (
        "pos", "supply", "supply0", "consumer_pos", "demand0", "remaining", "radius", "active",
        "contributed", "assignment", "assign_optimal", "steps", "outstanding", "pers_met_sum",
        "pers_delivered", "collisions", "drain_step", "drain_agent", "assign_gap", *EVENT_STATE,
    )  # fmt: skip

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Every state tensor and the generator state (for exact resume of a training run)."""
        sd = {k: getattr(self, k).clone() for k in self._STATE}
        sd["generator"] = self.gen.get_state()
        return sd

    #: State added after checkpoints were first written: restored when present, else derived.
    _LATER = ("pers_delivered", "drain_step", "drain_agent", "assign_gap", *EVENT_STATE)

    def load_state_dict(self, sd: dict[str, torch.Tensor]) -> None:
        """Restore ``state_dict()``. A state saved before ``pers_delivered`` existed gets it
        recomputed from the positions and supplies (exact unless discharging); one saved before
        random drains existed has none pending."""
        missing = [k for k in (*self._STATE, "generator") if k not in sd and k not in self._LATER]
        if missing:
            raise ValueError(f"environment state is missing {missing}")
        for k in self._STATE:
            if k not in sd:
                continue
            cur = getattr(self, k)
            if sd[k].shape != cur.shape:
                raise ValueError(
                    f"environment state {k} has shape {tuple(sd[k].shape)}, expected {tuple(cur.shape)}"
                )
            setattr(self, k, sd[k].to(device=cur.device, dtype=cur.dtype).clone())
        self.gen.set_state(sd["generator"].clone())
        if "pers_delivered" not in sd:
            at = at_consumer(self._dist(), self.radius, self.active)
            self.pers_delivered = self._outstanding(at, self.supply)[1].sum((2, 3))

    # ------------------------------------------------------------------ helpers
    def _dist(self, idx: torch.Tensor | None = None) -> torch.Tensor:
        """Agent-to-consumer distances ``[B, N, M]`` (of environments ``idx`` if given)."""
        if idx is None:
            return pairwise_dist(self.pos, self.consumer_pos)
        return pairwise_dist(self.pos[idx], self.consumer_pos[idx])

    def _outstanding(
        self, at: torch.Tensor, supply: torch.Tensor, idx: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``delivery.outstanding`` for all environments, or for ``idx`` (``at`` and ``supply``
        then hold those rows only)."""
        de0 = self.demand0 if idx is None else self.demand0[idx]
        rem = self.remaining if idx is None else self.remaining[idx]
        return outstanding(at, supply, de0, rem, self._pers)

    def refresh_outstanding(self, idx: torch.Tensor) -> None:
        """Recompute ``outstanding`` and ``pers_delivered`` of environments ``idx`` from their
        positions and supplies (after a reset or an event, ``lgtc.env.events``)."""
        at = at_consumer(self._dist(idx), self.radius[idx], self.active[idx])
        out, deliv = self._outstanding(at, self.supply[idx], idx)
        self.outstanding[idx] = out
        self.pers_delivered[idx] = deliv.sum((2, 3))

    # ----- the delivery in either form (``delivery``): ``at`` is at_consumer's one-hot
    # [b, N, M] (dense) or consumer_index's [b, N] (sparse), and quantities [b, N, M, K] or
    # [b, N, K] accordingly
    def _sparse(self) -> bool:
        """Whether ``step`` takes the per-agent form (``delivery``)."""
        if self.delivery not in DELIVERY_MODES:
            raise ValueError(
                f"delivery={self.delivery!r} is invalid: accepted values are {DELIVERY_MODES}"
            )
        if self.delivery == "auto":
            return self.cfg.n_agents >= SPARSE_DELIVERY_MIN_AGENTS
        return self.delivery == "sparse"

    def _at(self, dist: torch.Tensor) -> torch.Tensor:
        if self._sparse():
            return consumer_index(dist, self.radius, self.active)
        return at_consumer(dist, self.radius, self.active)

    @staticmethod
    def _per_agent(at: torch.Tensor, x: torch.Tensor, kinds: bool = True) -> torch.Tensor:
        """What each agent gives, ``[b, N, K]`` (``[b, N]`` summed over kinds if not ``kinds``)."""
        if at.dim() == 2:
            return x if kinds else x.sum(-1)
        return x.sum(2) if kinds else x.sum((2, 3))

    def _contribute(self, at: torch.Tensor, q: torch.Tensor) -> None:
        """``contributed [B, N, M, K] |= q > 0`` (only the agents' own consumers in 'sparse')."""
        if at.dim() == 3:
            self.contributed = self.contributed | (q > 0)
            return
        b, i = (at >= 0).nonzero(as_tuple=True)
        m = at[b, i]
        self.contributed[b, i, m] = self.contributed[b, i, m] | (q[b, i] > 0)

    def requirement(self) -> torch.Tensor:
        """Demand that Eq. QP allocates ``[B, M, K]``: open instantaneous demand, and the full
        persistent demand (an agent must stay to serve it)."""
        return self.remaining * self._inst + self.demand0 * self._pers

    def _reassign(self, idx: torch.Tensor, dist: torch.Tensor | None = None) -> None:
        """Recompute the optimal assignment (Eq. QP) for environments ``idx``; where a
        consumer has yet to appear (a pending ``demand`` event, ``lgtc.env.events``) Eq. QP is
        solved without it, since its one-agent-per-consumer constraint would park an agent there."""
        if idx.numel() == 0:
            return
        hidden = hidden_consumers(self, idx)  # [n] the consumer yet to appear, -1: none
        for sel in (hidden < 0, hidden >= 0):
            if bool(sel.any()):
                self._solve_assignment(
                    idx[sel], hidden[sel], None if dist is None else dist[idx[sel]]
                )

    def _solve_assignment(
        self, idx: torch.Tensor, hidden: torch.Tensor, dist: torch.Tensor | None = None
    ) -> None:
        """Eq. QP for environments ``idx``, all without consumer ``hidden [n]`` or all with
        every consumer (``hidden`` -1); ``dist`` their current ``_dist(idx)`` if known."""
        from lgtc.assign import solve_assignment

        req = self.requirement()[idx].clamp_min(self.cfg.assign_demand_floor)  # see the field
        dist = self._dist(idx) if dist is None else dist  # [n, N, M]
        # mid-episode ("bounded" only): improve the current assignment, in the event time limit
        start = torch.where(self.steps[idx, None] > 0, self.assignment[idx], -1).cpu()
        cols = None
        if bool(hidden[0] >= 0):
            n, M = len(idx), self.cfg.n_consumers
            keep = torch.arange(M, device=self.device) != hidden.unsqueeze(-1)
            cols = keep.nonzero()[:, 1].view(n, M - 1)  # [n, M - 1] the consumers present
            req = req.gather(1, cols.unsqueeze(-1).expand(-1, -1, self.cfg.n_kinds))
            dist = dist.gather(2, cols.unsqueeze(1).expand(-1, self.cfg.n_agents, -1))
            start = torch.full_like(start, -1)  # another problem: solved from scratch
        warm = bool((start >= 0).any())
        limit = self.cfg.assign_event_time_limit if warm else self.cfg.assign_time_limit
        res = solve_assignment(
            self.supply[idx],
            req,
            dist,
            self.active[idx],
            method=self.cfg.assign_solver,
            time_limit=limit if self.cfg.assign_solver in ("bounded", "auto") else None,
            rel_gap=self.cfg.assign_rel_gap,
            exact_max_agents=self.cfg.assign_exact_max_agents,
            start=start,
        )
        a = res.assignment.to(self.device)
        if cols is not None:  # back to the consumers' own indices
            a = torch.where(a >= 0, cols.gather(1, a.clamp_min(0)), a)
        self.assignment[idx] = a
        self.assign_optimal[idx] = res.optimal.to(self.device)
        self.assign_gap[idx] = res.gap.to(self.device)

    def _reward_target(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The consumer ``rw_id`` aims each agent at ``[B, N]`` and whether it has one: the
        Eq. QP assignment, or the nearest wanting consumer in the current state (before the
        step's motion; ``RewardConfig.assign_target``)."""
        if self.cfg.reward.assign_target == "assignment":
            return self.assignment.clamp_min(0), self.assignment >= 0
        return nearest_wanting(
            self.pos, self.supply, self.consumer_pos, self.radius, self.outstanding, self.demand0,
            self._pers > 0, self.active,
        )  # fmt: skip

    def observe(self, pair_dist: torch.Tensor | None = None) -> Obs:
        """The team observation (docs/semantics.md §1): local data per agent plus the graph
        support ``S``. ``pair_dist`` may pass the current agent-to-agent distances ``[B, N, N]``.
        Where the capped graph is found on the grid (``graph.grid_applies``, no ``pair_dist``)
        ``S`` comes as neighbour lists (``Obs.neighbors``; the dense ``S`` built on its first
        read, the same values)."""
        c = self.cfg
        S, nbr = None, None
        if pair_dist is None and grid_applies(
            self.pos, c.comm_radius, self.active, c.comm_max_neighbors
        ):
            nbr = support_lists(self.pos, c.comm_radius, self.active, c.comm_max_neighbors)
        else:
            S = support_matrix(
                self.pos, c.comm_radius, self.active, pair_dist, c.comm_max_neighbors
            )
        return Obs(
            agent_pos=self.pos.clone(),
            agent_supply=self.supply.clone(),
            consumer_pos=self.consumer_pos.clone(),
            consumer_demand=self.outstanding.clone(),
            consumer_radius=self.radius.clone(),
            kind_mode=self.kind_mode,
            S=S,
            active=self.active.clone(),
            **self._consumer_obs(),
            neighbors=nbr,
        )

    def _consumer_obs(self) -> dict[str, torch.Tensor]:
        """The optional consumer broadcasts, from one ``at_consumer`` (the delivery's rule):
        ``observe_coverage``, each consumer's initial demand and the persistent supply of the
        active agents at it; ``observe_presence``, how many active agents are at it."""
        c, out = self.cfg, {}
        if not (c.observe_coverage or c.observe_presence):
            return out
        at = at_consumer(self._dist(), self.radius, self.active).to(self.dtype)  # [B, N, M]
        if c.observe_coverage:
            present = torch.einsum("bnm,bnk->bmk", at, self.supply * self._pers)
            out.update(consumer_demand0=self.demand0.clone(), consumer_supply=present)
        if c.observe_presence:
            out["consumer_present"] = at.sum(1)  # [B, M]
        return out

    def _check_actions(self, actions: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        shape = (self.B, c.n_agents, c.dim)
        if not isinstance(actions, torch.Tensor):
            raise TypeError(
                f"actions must be a torch.Tensor of shape {shape}, got {type(actions).__name__}"
            )
        if tuple(actions.shape) != shape:
            raise ValueError(
                f"actions has shape {tuple(actions.shape)}: expected [B, N, n] = {shape}"
            )
        actions = actions.to(device=self.device, dtype=self.dtype)
        if not torch.isfinite(actions).all():
            raise ValueError("actions contain NaN or infinite values")
        if c.strict_actions:
            speed = actions.norm(dim=-1, keepdim=True)  # [B, N, 1]
            if (speed > c.v_max * (1 + 1e-5)).any():
                raise ValueError(
                    f"actions exceed v_max={c.v_max} (max |u| = {speed.max().item():.4g}); "
                    "accepted: |u|_2 <= v_max, or set strict_actions=False to clip radially"
                )
            return actions
        return radial_clip(actions, c.v_max)

    # ------------------------------------------------------------------ step
    def step(
        self, actions: torch.Tensor
    ) -> tuple[Obs, torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """Advance every environment by ``dt``.

        Returns ``(obs, reward[B, N], terminated[B], truncated[B], info)``; ``info`` holds each
        reward term (``info["terms"]``), the released / delivered quantities, the assignment
        used for ``rw_id``, collisions and the running demand-satisfied metric.
        """
        c = self.cfg
        u = self._check_actions(actions)
        if bool((self.steps >= c.max_steps).any()):
            raise RuntimeError("step() called on an episode past max_steps: call reset() first")
        # Scripted drains happen before motion: a drained agent is disabled at once.
        drained = self._apply_drains() | apply_events(self)  # lgtc.env.events
        newly_disabled = self._disable_empty() if c.discharging else torch.zeros_like(self.active)
        rewarded = self.active.clone()  # agents in the game for this step's reward
        u = u * self.active.unsqueeze(-1)  # disabled agents stop
        target, has_target = self._reward_target()  # chosen from what the agents observe now

        pos_prev = self.pos
        raw = pos_prev + c.dt * u
        pos = raw.clamp(-1.0, 1.0)  # positions never leave Q
        overshoot = (raw - pos).norm(dim=-1)  # [B, N]
        self.pos = pos

        dist = self._dist()  # [B, N, M]
        at = self._at(dist)  # [B, N, M] one-hot, or [B, N] consumer index ('sparse')
        outstanding_prev = self.outstanding
        required = (self.requirement() > SATISFIED_TOL).any(-1)  # [B, M]

        # Instantaneous kinds: delivered in full on arrival, in agent-index order.
        q = release(at, self.supply * self._inst, self.remaining * self._inst)
        rem_prev = self.remaining
        self.remaining = (self.remaining - received(at, q, self.cfg.n_consumers)).clamp_min(0.0)
        self.supply = self.supply - self._per_agent(at, q)
        self._contribute(at, q)
        completed = (
            (rem_prev > SATISFIED_TOL) & (self.remaining <= SATISFIED_TOL) & (self._inst > 0)
        )

        # Persistent kinds: delivered while the agent stays (supplies not consumed...).
        self.outstanding, deliv = self._outstanding(at, self.supply)
        # ...except in the discharging variant, where a delivering supply decays.
        if c.discharging and c.discharge_rate > 0:
            decay = c.discharge_rate * c.dt * (self._per_agent(at, deliv) > 0).to(self.dtype)
            self.supply = (self.supply - decay * self._pers).clamp_min(0.0)
            newly_disabled = newly_disabled | self._disable_empty()  # landed at end of step

        reach = penalty_reach(c.reward, c.collision_eps)  # rw_ij's pairs (the count's at eps)
        pair, close = self._pairs(pos, rewarded, reach, at.dim() == 2)
        tr = Transition(
            pos_prev=pos_prev,
            pos=pos,
            overshoot=overshoot,
            outstanding_prev=outstanding_prev,
            outstanding=self.outstanding,
            demand0=self.demand0,
            required=required,
            at=at,
            released_inst=q,
            delivered_pers=deliv,
            delivered_pers_prev=self.pers_delivered,
            completed=completed,
            contributed=self.contributed,
            target_pos=self.consumer_pos.gather(1, target.unsqueeze(-1).expand(-1, -1, c.dim)),
            target_radius=self.radius.gather(1, target),
            has_target=has_target,
            pair_dist=pair if close is None else close,
            active=rewarded,
        )
        terms = reward_terms(tr, c.reward, c.collision_eps)
        self.pers_delivered = self._per_agent(at, deliv, kinds=False)
        reward = torch.stack([terms[k] for k in TERMS]).sum(0)

        n_coll = self._collisions(pair, close)
        self.collisions += n_coll
        self.pers_met_sum += deliv.sum(tuple(range(1, deliv.dim())))
        self.steps += 1
        assign_used = self.assignment.clone()

        # Events that change supplies or demands trigger a new assignment (docs/semantics.md §3).
        changed = (q.sum(tuple(range(1, q.dim()))) > 0) | newly_disabled.any(-1) | drained
        self._reassign(changed.nonzero().squeeze(-1), dist if at.dim() == 2 else None)

        truncated = self.steps >= c.max_steps
        terminated = torch.zeros_like(truncated)
        info = self._step_info(at, q, deliv, terms, assign_used, n_coll, newly_disabled)
        return self.observe(pair), reward, terminated, truncated, info

    def _step_info(
        self,
        at: torch.Tensor,
        q: torch.Tensor,
        deliv: torch.Tensor,
        terms: dict[str, torch.Tensor],
        assign_used: torch.Tensor,
        n_coll: torch.Tensor,
        newly_disabled: torch.Tensor,
    ) -> dict:
        """``step``'s ``info``: the reward terms and what was released and delivered."""
        return {
            "terms": terms,
            "released": self._per_agent(at, q),  # [B, N, K] instantaneous released per agent
            "delivered_persistent": self._per_agent(at, deliv),  # [B, N, K]
            # [B, M, K] instantaneous and persistent quantities received per consumer
            "released_at": received(at, q, self.cfg.n_consumers),
            "delivered_at": received(at, deliv, self.cfg.n_consumers),
            "assignment": assign_used,  # [B, N] used for rw_id on this step
            "assign_optimal": self.assign_optimal.clone(),
            "collisions": n_coll,
            "demand_satisfied": self.demand_satisfied(),
            "newly_disabled": newly_disabled,
        }

    def _pairs(
        self, pos: torch.Tensor, rewarded: torch.Tensor, reach: float, sparse: bool
    ) -> tuple[torch.Tensor | None, ClosePairs | None]:
        """The agents' distances ``[B, N, N]`` and / or the ``ClosePairs`` under ``reach`` of
        the ``rewarded [B, N]`` agents ('sparse' delivery). Where the capped graph is found on
        the grid of cells (``graph.grid_applies``), the pairs come from the grid too and the
        distances are not formed (None: ``observe`` builds ``S`` on the grid); the same lists
        and values (docs/design.md, "Swarm scale")."""
        c = self.cfg
        if sparse and grid_applies(pos, c.comm_radius, self.active, c.comm_max_neighbors):
            return None, ClosePairs.near(pos, rewarded, reach)
        pair = pairwise_dist(pos, pos)  # [B, N, N]
        return pair, ClosePairs.of(pair, rewarded, reach) if sparse else None

    def _collisions(self, pair: torch.Tensor | None, close: ClosePairs | None) -> torch.Tensor:
        """``[B]`` the pairs ``i < j`` of active agents closer than ``collision_eps``."""
        if close is not None:  # of the agents still active (a discharged one has landed)
            # the lists reach rw_ij's penalty_reach, which a collision_margin widens past eps
            keep = (close.i < close.j) & (close.d < self.cfg.collision_eps)
            keep &= self.active[close.b, close.i] & self.active[close.b, close.j]
            return torch.bincount(close.b[keep], minlength=self.B)
        assert pair is not None  # (the distances are formed when the pairs are not)
        both = self.active.unsqueeze(2) & self.active.unsqueeze(1)
        return ((pair < self.cfg.collision_eps) & both & self._upper).sum((1, 2))

    # ------------------------------------------------------------------ discharging
    def _apply_drains(self) -> torch.Tensor:
        """Scripted drains of ``cfg.drain_events`` and random ones (``random_drain_prob``) due
        at the current step; ``[B]`` bool."""
        drained = torch.zeros(self.B, dtype=torch.bool, device=self.device)
        for step, agent in self.cfg.drain_events:
            due = self.steps == step
            if due.any():
                self.drain(due, agent)
                drained |= due
        due = self.steps == self.drain_step
        if due.any():
            b = due.nonzero().squeeze(-1)
            self.supply[b, self.drain_agent[b]] *= 1.0 - self._pers  # [b, K]
            drained |= due
        return drained

    def _draw_drains(self, idx: torch.Tensor) -> None:
        """The random drain of each new episode ``idx`` (``cfg.random_drain_prob``): its step
        (``-1``: none) and its agent, among those carrying a persistent kind. Nothing is drawn
        when the probability is 0, so the generator's stream is the same as without it."""
        self.drain_step[idx] = -1
        p, T = self.cfg.random_drain_prob, self.cfg.max_steps
        if p == 0:
            return
        n = len(idx)
        has = torch.rand(n, generator=self.gen) < p
        step = T // 4 + (torch.rand(n, generator=self.gen) * (T // 2)).long()
        carries = (self.supply[idx] * self._pers).sum(-1) > 0  # [n, N]
        score = torch.rand(carries.shape, generator=self.gen).to(self.device)
        agent = score.masked_fill(~carries, -1.0).argmax(-1)
        has = has.to(self.device) & carries.any(-1)
        self.drain_step[idx] = torch.where(has, step.to(self.device), self.drain_step[idx])
        self.drain_agent[idx] = agent

    def drain(self, env_mask: torch.Tensor, agent: int) -> None:
        """Drop ``agent``'s persistent supplies to zero in the environments of ``env_mask[B]``
        (a scripted discharge; the agent is disabled at the end of the step)."""
        keep = 1.0 - env_mask.to(self.dtype).unsqueeze(-1) * self._pers  # [B, K]
        self.supply[:, agent] = self.supply[:, agent] * keep

    def disable(self, agent: int, env_mask: torch.Tensor | None = None) -> None:
        """Take ``agent`` out of the game at once in the environments of ``env_mask[B]`` (all
        if None): a drone that landed or was lost (the deployment runtime's rule for an agent
        whose set-points stop). As for a discharged agent (docs/semantics.md §1), it stops,
        leaves the communication graph, delivers nothing and gets no reward; the assignment is
        recomputed where it was active."""
        self._set_active(agent, env_mask, False)

    def _set_active(self, agent: int, env_mask: torch.Tensor | None, on: bool) -> None:
        """``active[:, agent] = on`` where ``env_mask[B]`` (all if None); the assignment is
        recomputed where that changed it."""
        if not isinstance(agent, int) or not 0 <= agent < self.cfg.n_agents:
            raise ValueError(
                f"agent={agent!r} is invalid: accepted values are ints in [0, {self.cfg.n_agents})"
            )
        mask = torch.ones(self.B, dtype=torch.bool, device=self.device)
        if env_mask is not None:
            mask = env_mask.to(device=self.device, dtype=torch.bool)
        changed = mask & (self.active[:, agent] != on)
        self.active[:, agent] = torch.where(mask, on, self.active[:, agent])
        self._reassign(changed.nonzero().squeeze(-1))

    def enable(self, agent: int, env_mask: torch.Tensor | None = None) -> None:
        """Put ``agent`` back into the game in the environments of ``env_mask[B]`` (all if
        None), the inverse of ``disable``: a landed drone that flies again (the deployment
        runtime's rule for an agent whose process is back). It rejoins the communication graph
        and the assignment is recomputed where it was inactive."""
        self._set_active(agent, env_mask, True)

    def _disable_empty(self) -> torch.Tensor:
        """Disable agents whose persistent supplies all reached zero (they carried some)."""
        had = (self.supply0 * self._pers).sum(-1) > 0
        empty = (self.supply * self._pers).sum(-1) <= 0
        newly = had & empty & self.active
        self.active = self.active & ~newly
        return newly

    # ------------------------------------------------------------------ metrics
    def demand_satisfied(self) -> torch.Tensor:
        """``[B]`` fraction of the total initial demand met so far in the episode: the
        instantaneous demand delivered plus the persistent demand met, time-averaged."""
        total = self.demand0.sum((1, 2)).clamp_min(1e-12)
        inst = ((self.demand0 - self.remaining) * self._inst).sum((1, 2))
        pers = self.pers_met_sum / self.steps.clamp_min(1).to(self.dtype)
        return (inst + pers) / total
