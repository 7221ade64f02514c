"""Team and demand events in the middle of an episode (docs/design.md, "Events and the adaptation
suite"; the paper's Figs. 6-7 and its
claim that clustering "facilitates agent reallocation when required by changes in consumer
demand or team dynamics").

With ``EnvConfig.event_kinds`` non-empty, each new episode draws, with probability
``event_prob``, one event of a kind drawn uniformly from that tuple, due at a step drawn
uniformly in ``event_window * max_steps`` (at least step 1). Kinds:

- ``drain``: an agent's persistent supplies drop to 0 and it lands (disabled) at once;
- ``loss``: an agent disappears (disabled, supplies kept: it simply leaves the game);
- ``loss2``: two agents disappear at once;
- ``join``: an agent slot is inactive from the reset, parked at a random point of the arena's
  edge; at the event it becomes active there with the supply it was dealt;
- ``demand``: a new consumer appears: one consumer's demand is held at 0 from the reset (it
  requires nothing, Eq. QP is solved without it, and the agents see it as a consumer with no
  outstanding demand) and is restored to its dealt value at the event.

Which agent a ``drain`` / ``loss`` takes (``EnvConfig.event_target``): ``covering`` prefers an
active agent that is alone inside the area of a consumer that still requires something at
that moment (so the event uncovers it, the paper's rule; ``lgtc.experiments.discharge``), then any active agent
(``drain``: carrying a persistent kind), in the order of a random score drawn at reset;
``random`` ignores coverage. The event is applied before the step's motion, like a scripted
drain; the outstanding demand is recomputed at once (the event itself pays no reward) and the
assignment (Eq. QP) is recomputed on that step. An event with no eligible agent does nothing
(``event_done`` stays False).

Every draw happens at reset and only when ``event_kinds`` is non-empty, so the default task's
random stream (and its trajectories) are unchanged.
"""

from __future__ import annotations

from typing import Protocol

import torch

from lgtc.env.config import EVENT_KINDS, EnvConfig
from lgtc.env.delivery import at_consumer
from lgtc.env.graph import pairwise_dist
from lgtc.env.rewards import SATISFIED_TOL

#: The event state of ``ResourceEnv`` (saved by ``state_dict``).
EVENT_STATE = (
    "event_step", "event_kind", "event_agents", "event_consumer", "event_score",
    "event_demand", "event_done",
)  # fmt: skip


class EventEnv(Protocol):
    """What the events read and write of ``lgtc.env.core.ResourceEnv`` (the environment
    passes itself): its ``B`` environments of ``N`` agents, ``M`` consumers and ``K`` kinds."""

    cfg: EnvConfig
    B: int
    device: torch.device
    dtype: torch.dtype
    gen: torch.Generator
    persistent: torch.Tensor  # [K] bool
    steps: torch.Tensor  # [B]
    pos: torch.Tensor  # [B, N, dim]
    active: torch.Tensor  # [B, N]
    supply: torch.Tensor  # [B, N, K]
    consumer_pos: torch.Tensor  # [B, M, dim]
    radius: torch.Tensor  # [B, M]
    demand0: torch.Tensor  # [B, M, K]
    remaining: torch.Tensor  # [B, M, K]
    event_step: torch.Tensor
    event_kind: torch.Tensor
    event_agents: torch.Tensor
    event_consumer: torch.Tensor
    event_score: torch.Tensor
    event_demand: torch.Tensor
    event_done: torch.Tensor

    def requirement(self) -> torch.Tensor: ...

    def refresh_outstanding(self, idx: torch.Tensor) -> None: ...


def alloc_events(env: EventEnv) -> None:
    """The event tensors: step ``[B]`` (-1: none), kind ``[B]`` (index in ``EVENT_KINDS``;
    -1: none), the agents taken or joined ``[B, 2]`` (-1: none), the consumer that appears
    ``[B]`` (-1), the agents' random order ``[B, N]``, its held demand ``[B, K]`` and whether
    the event took place ``[B]``."""
    B, N, K, dev = env.B, env.cfg.n_agents, env.cfg.n_kinds, env.device
    env.event_step = torch.full((B,), -1, dtype=torch.long, device=dev)
    env.event_kind = torch.full((B,), -1, dtype=torch.long, device=dev)
    env.event_agents = torch.full((B, 2), -1, dtype=torch.long, device=dev)
    env.event_consumer = torch.full((B,), -1, dtype=torch.long, device=dev)
    env.event_score = torch.zeros(B, N, dtype=env.dtype, device=dev)
    env.event_demand = torch.zeros(B, K, dtype=env.dtype, device=dev)
    env.event_done = torch.zeros(B, dtype=torch.bool, device=dev)


def _edge_points(gen: torch.Generator, n: int, N: int, dim: int) -> torch.Tensor:
    """``[n, N, dim]`` points uniform on the boundary of ``[-1, 1]^dim`` (a face, then a point
    of it)."""
    pts = 2.0 * torch.rand(n, N, dim, generator=gen, dtype=torch.float64) - 1.0
    axis = torch.randint(dim, (n, N, 1), generator=gen)
    side = torch.randint(2, (n, N, 1), generator=gen).to(torch.float64) * 2.0 - 1.0
    return pts.scatter(-1, axis, side)


def draw_events(env: EventEnv, idx: torch.Tensor) -> None:
    """Draw the event of each new episode ``idx`` (after the scene is loaded, before the first
    assignment) and set up the ``join`` / ``demand`` kinds' initial state. Nothing is drawn
    when ``event_kinds`` is empty."""
    c = env.cfg
    env.event_step[idx] = -1
    env.event_kind[idx] = -1
    env.event_agents[idx] = -1
    env.event_consumer[idx] = -1
    env.event_done[idx] = False
    if not c.event_kinds:
        return
    n, N, M, T, g = len(idx), c.n_agents, c.n_consumers, c.max_steps, env.gen
    to = {"device": env.device}
    has = torch.rand(n, generator=g) < c.event_prob
    which = torch.randint(len(c.event_kinds), (n,), generator=g)
    lo, hi = c.event_window
    step = (T * (lo + (hi - lo) * torch.rand(n, generator=g, dtype=torch.float64))).long()
    step = step.clamp(1, T - 1)
    score = torch.rand(n, N, generator=g, dtype=torch.float64)
    consumer = torch.randint(M, (n,), generator=g)
    edge = _edge_points(g, n, 1, c.dim)[:, 0]  # [n, dim]
    kind = torch.tensor([EVENT_KINDS.index(k) for k in c.event_kinds])[which]
    kind = torch.where(has, kind, torch.full_like(kind, -1)).to(**to)
    env.event_kind[idx] = kind
    env.event_step[idx] = torch.where(kind >= 0, step.to(**to), env.event_step[idx])
    env.event_score[idx] = score.to(device=env.device, dtype=env.dtype)
    # join: the slot with the highest score waits at the edge, inactive.
    j = (kind == EVENT_KINDS.index("join")).nonzero().squeeze(-1)
    if j.numel():
        b, slot = idx[j], score.to(**to)[j].argmax(-1)
        env.active[b, slot] = False
        env.pos[b, slot] = edge.to(device=env.device, dtype=env.dtype)[j]
        env.event_agents[b, 0] = slot
    # demand: one consumer's demand is held at 0 until the event.
    d = (kind == EVENT_KINDS.index("demand")).nonzero().squeeze(-1)
    if d.numel():
        b, m = idx[d], consumer.to(**to)[d]
        env.event_consumer[b] = m
        env.event_demand[b] = env.demand0[b, m]
        env.demand0[b, m] = 0.0
        env.remaining[b, m] = 0.0


def hidden_consumers(env: EventEnv, idx: torch.Tensor) -> torch.Tensor:
    """``[len(idx)]`` the consumer of a pending ``demand`` event in environments ``idx`` (not
    appeared yet), -1 where none: ``ResourceEnv._reassign`` solves Eq. QP without it."""
    none = torch.full((len(idx),), -1, dtype=torch.long, device=env.device)
    if not env.cfg.event_kinds:
        return none
    pending = (env.event_consumer[idx] >= 0) & ~env.event_done[idx]
    return torch.where(pending, env.event_consumer[idx], none)


def _pick(env: EventEnv, b: torch.Tensor, eligible: torch.Tensor, count: int) -> torch.Tensor:
    """``[len(b), count]`` agents taken in environments ``b`` among ``eligible [len(b), N]``
    (-1 where fewer are eligible): see the module's ``event_target`` rule."""
    score = env.event_score[b].clone()
    if env.cfg.event_target == "covering":
        at = at_consumer(
            pairwise_dist(env.pos[b], env.consumer_pos[b]), env.radius[b], env.active[b]
        )  # [b, N, M]
        needs = (env.requirement()[b] > SATISFIED_TOL).any(-1)  # [b, M]
        alone = (at & ((at.sum(1) == 1) & needs).unsqueeze(1)).any(-1)  # [b, N]
        score = score + 2.0 * alone.to(score.dtype)  # scores are in [0, 1)
    score = score.masked_fill(~eligible, -1.0)
    top = score.topk(count, dim=-1)
    return torch.where(top.values >= 0, top.indices, torch.full_like(top.indices, -1))


def apply_events(env: EventEnv) -> torch.Tensor:
    """Apply the events due at the current step; ``[B]`` bool where one took place."""
    fired = torch.zeros(env.B, dtype=torch.bool, device=env.device)
    due = (env.steps == env.event_step) & (env.event_kind >= 0)
    if not due.any():
        return fired
    pers = env.persistent  # [K]
    for k, name in enumerate(EVENT_KINDS):
        b = (due & (env.event_kind == k)).nonzero().squeeze(-1)
        if not b.numel():
            continue
        if name in ("drain", "loss", "loss2"):
            eligible = env.active[b].clone()
            if name == "drain":
                eligible &= (env.supply[b][..., pers] > 0).any(-1)
            who = _pick(env, b, eligible, 2 if name == "loss2" else 1)  # [b, count]
            env.event_agents[b, : who.shape[1]] = who
            ok = (who >= 0).all(-1)
            b, who = b[ok], who[ok]
            for col in range(who.shape[1]):
                if name == "drain":
                    env.supply[b, who[:, col]] *= (~pers).to(env.dtype)
                env.active[b, who[:, col]] = False
        elif name == "join":
            env.active[b, env.event_agents[b, 0]] = True
        else:  # demand
            m = env.event_consumer[b]
            env.demand0[b, m] = env.event_demand[b]
            env.remaining[b, m] = env.event_demand[b]
        fired[b] = True
    env.event_done |= fired
    b = fired.nonzero().squeeze(-1)
    if b.numel():
        env.refresh_outstanding(b)
    return fired
