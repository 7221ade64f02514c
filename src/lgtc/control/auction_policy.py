"""The consensus auction for the batched environment: ``lgtc.control.auction``'s rules for
every agent of ``B`` environments at once, a ``lgtc.env.Policy`` (docs/auction.md).

What agent ``i`` uses is what it may know: its own position and supply, the consumers'
positions, radii and demand as its observation carries them, and the tables its neighbours in
``obs.S`` broadcast on the previous tick (the ``inbox_size`` nearest). No global state, no
central solver: tests/control/test_auction.py runs one ``AgentAuction`` per agent on the same
inputs and gets the same tables and winners.

Each table entry is packed into one int64 word ``(key << AGE_BITS) | (2^AGE_BITS - 1 - age)``
(``key`` as ``auction.entry_keys``; -1: empty), so that the max-consensus of a slot (the best
key, the least age among its holders) is one ``amax`` over the inbox.
"""

from __future__ import annotations

import math

import torch

from lgtc.control.auction import AGE_BITS, BID_SCALE, KEY_BASE, MAX_BID, AuctionConfig
from lgtc.control.common import p_control, require
from lgtc.env.config import PERSISTENT, EnvConfig
from lgtc.env.core import ResourceEnv
from lgtc.env.obs import Obs

_AGE_MAX = 2**AGE_BITS - 1
#: Elements of one chunk of the inbox gather ``[B, c, k, L]`` (memory, not results).
_CHUNK = 2_000_000


def pack(bid: torch.Tensor, winner: torch.Tensor, age: torch.Tensor) -> torch.Tensor:
    """Words of entries (``winner < 0``: empty, -1)."""
    key = bid * KEY_BASE + (KEY_BASE - 1 - winner)
    return torch.where(winner >= 0, (key << AGE_BITS) | (_AGE_MAX - age), -1)


def unpack(word: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(bid, winner, age)`` of words (empty: 0, -1, 0)."""
    full = word >= 0
    key = word >> AGE_BITS
    bid = torch.where(full, key // KEY_BASE, 0)
    winner = torch.where(full, KEY_BASE - 1 - key % KEY_BASE, -1)
    age = torch.where(full, _AGE_MAX - (word & _AGE_MAX), 0)
    return bid, winner, age


def batched_bids(
    pos: torch.Tensor, supply: torch.Tensor, consumer_pos: torch.Tensor, demand: torch.Tensor,
    cfg: AuctionConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
    """``auction.slot_bids`` for every agent, float64: ``pos [B, N, n]``, ``supply [B, N, K]``,
    ``consumer_pos [B, M, n]``, ``demand [B, M, K]`` -> ``bids [B, N, L]`` (int64), ``values
    [B, N, L]``, ``open [B, L]``."""
    B, N, K = supply.shape
    M, J = demand.shape[1], cfg.slots_per_kind
    j = torch.arange(J, dtype=torch.float64)
    so = supply[:, :, None, :, None]  # [B, N, 1, K, 1]
    v = (demand[:, None, :, :, None] - j * so).clamp_min(0.0)
    v = torch.minimum(v, so).reshape(B, N, M, K * J)
    diff = consumer_pos[:, None] - pos[:, :, None]  # [B, N, M, n]
    dist = (diff * diff).sum(-1).sqrt()  # [B, N, M]
    score = v / (1.0 + cfg.travel_weight * dist)[..., None]
    if bool((score * BID_SCALE >= MAX_BID).any()):
        raise ValueError(f"a score of {float(score.max())!r} is invalid: accepted values are < 2^10")
    bids = torch.where(v > cfg.tol, (score * BID_SCALE).floor().long(), 0)
    open_ = (demand.reshape(B, M * K) > cfg.tol).repeat_interleave(J, dim=1)
    return bids.reshape(B, N, -1), v.reshape(B, N, -1), open_


def inbox(pos: torch.Tensor, S: torch.Tensor, active: torch.Tensor, k: int | None) -> torch.Tensor:
    """``[B, N, k']`` the senders each agent merges (-1: none): its neighbours in ``S``, the
    ``k`` nearest (ties to the lower index; all if None)."""
    B, N, _ = pos.shape
    nb = (S > 0) & active[:, None, :] & active[:, :, None]
    nb &= ~torch.eye(N, dtype=torch.bool, device=pos.device)
    diff = pos[:, None, :, :] - pos[:, :, None, :]  # [B, N (receiver), N (sender), n]
    d2 = torch.where(nb, (diff * diff).sum(-1), math.inf)
    kk = N - 1 if k is None else min(k, N - 1)
    d2s, order = torch.sort(d2, dim=-1, stable=True)
    order, d2s = order[..., :kk], d2s[..., :kk]
    return torch.where(torch.isfinite(d2s), order, -1)


def merge(sent: torch.Tensor, senders: torch.Tensor) -> torch.Tensor:
    """The max-consensus of every agent's slots: ``sent [B, N, L]`` the words as received
    (aged, filtered), ``senders [B, N, k]``; the receiver's own word is ``sent`` too. Entries
    that name the receiver are left out of its max (its claim is its own word)."""
    B, N, L = sent.shape
    k = senders.shape[-1]
    cols = torch.nonzero((sent >= 0).any(1).any(0)).squeeze(-1)  # slots with any entry
    if cols.numel() == 0 or k == 0:
        return torch.where(_names_self(sent), -1, sent)
    out = torch.full_like(sent, -1)
    s = sent[:, :, cols]  # [B, N, L']
    b = torch.arange(B)[:, None, None]
    best = torch.empty_like(s)
    step = max(1, _CHUNK // max(1, B * k * len(cols)))
    for a in range(0, N, step):
        idx = senders[:, a : a + step]  # [B, c, k]
        got = s[b, idx.clamp_min(0)]  # [B, c, k, L']
        got = torch.where((idx >= 0)[..., None], got, -1)
        best[:, a : a + step] = torch.maximum(got.amax(2), s[:, a : a + step])
    out[:, :, cols] = best
    return _own_authority(out, sent, senders)


def _names_self(word: torch.Tensor) -> torch.Tensor:
    """``[B, N, L]`` where agent ``i``'s word names ``i``."""
    N = word.shape[1]
    me = torch.arange(N)[None, :, None]
    return (word >= 0) & (KEY_BASE - 1 - (word >> AGE_BITS) % KEY_BASE == me)


def _own_authority(best: torch.Tensor, sent: torch.Tensor, senders: torch.Tensor) -> torch.Tensor:
    """Where the max names the receiver itself, the max over the other entries instead (its
    own word and its inbox's)."""
    fix = torch.nonzero(_names_self(best))  # [P, 3] (b, i, l)
    if fix.numel() == 0:
        return best
    b, i, l = fix.unbind(-1)
    src = torch.cat([i[:, None], senders[b, i]], dim=1)  # [P, 1 + k]
    got = sent[b[:, None], src.clamp_min(0), l[:, None]]  # [P, 1 + k]
    win = KEY_BASE - 1 - (got >> AGE_BITS) % KEY_BASE
    got = torch.where((src >= 0) & (got >= 0) & (win != i[:, None]), got, -1)
    best = best.clone()
    best[b, i, l] = got.amax(-1)
    return best


class AuctionPolicy:
    """Callable policy ``(env, obs) -> actions[B, N, n]``: one auction round per call, then
    P control to the won consumer's parking point (``auction.park_point``). ``env`` is read
    only for its step counter (a new episode clears the tables) and, when the observation does
    not carry ``consumer_demand0``, the persistent kinds' initial demand (as the heuristic:
    a consumer's demand is broadcast at the start). See the module docstring."""

    def __init__(self, env_cfg: EnvConfig, cfg: AuctionConfig | None = None) -> None:
        self.env_cfg = env_cfg
        self.cfg = cfg if cfg is not None else AuctionConfig()
        require(
            self.cfg.gain * env_cfg.dt <= 1, "AuctionConfig.gain",
            f"a number in (0, 1/dt = {1 / env_cfg.dt:g}]", self.cfg.gain,
        )  # fmt: skip
        self.word: torch.Tensor | None = None  # [B, N, L] int64, the tables as last sent
        self.ticks = 0
        self.received = 0.0  # messages merged, summed over agents and ticks
        self.sent = 0.0

    def _start(self, B: int, N: int) -> None:
        L = self.cfg.n_slots(self.env_cfg.n_consumers, self.env_cfg.n_kinds)
        self.word = torch.full((B, N, L), -1, dtype=torch.long)
        self.claim = torch.full((B, N), -1, dtype=torch.long)
        self.claim_bid = torch.zeros(B, N, dtype=torch.long)
        self.claim_value = torch.zeros(B, N, dtype=torch.float64)
        self.was_active = torch.zeros(B, N, dtype=torch.bool)

    def _clear(self, rows: torch.Tensor) -> None:
        """Fresh agents ``rows [B, N]`` (a new episode, a joining agent): empty tables."""
        self.word[rows] = -1
        self.claim[rows] = -1
        self.claim_bid[rows] = 0
        self.claim_value[rows] = 0.0

    def demand(self, env: ResourceEnv, obs: Obs) -> torch.Tensor:
        """``[B, M, K]`` float64 the demand allocated: outstanding on instantaneous kinds,
        the initial demand on persistent ones (docs/semantics.md §3)."""
        de0 = obs.consumer_demand0 if obs.consumer_demand0 is not None else env.demand0
        pers = (obs.kind_mode == PERSISTENT).to(obs.consumer_demand.device)
        return torch.where(pers, de0, obs.consumer_demand).double().cpu()

    def __call__(self, env: ResourceEnv, obs: Obs) -> torch.Tensor:
        goal, has = self.tick(obs, self.demand(env, obs), env.steps.cpu() == 0)
        pos = obs.agent_pos
        u = p_control(pos, goal.to(pos), self.cfg.gain, self.env_cfg.v_max)
        return u * has.to(pos.device).unsqueeze(-1).to(u.dtype)

    def tick(
        self, obs: Obs, demand: torch.Tensor, new_episode: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One round for all agents: ``demand [B, M, K]`` (float64), ``new_episode [B]``.
        Returns the parking points ``[B, N, n]`` (float64) and whether there is one ``[B, N]``."""
        pos = obs.agent_pos.double().cpu()
        B, N, _ = pos.shape
        if self.word is None or self.word.shape[:2] != (B, N):
            self._start(B, N)
        active = obs.active.cpu()
        self._clear(new_episode[:, None] | (active & ~self.was_active))
        self.was_active = active.clone()
        bids, values, open_ = batched_bids(
            pos, obs.agent_supply.double().cpu(), obs.consumer_pos.double().cpu(), demand, self.cfg
        )  # fmt: skip
        senders = inbox(pos, obs.S.cpu(), active, self.cfg.inbox_size)
        best = merge(self._as_received(open_), senders)
        self._claims(best, bids, values, open_, active)
        self.ticks += 1
        self.sent += float(active.sum())
        self.received += float((senders >= 0).sum())
        return self._goals(obs)

    def _as_received(self, open_: torch.Tensor) -> torch.Tensor:
        """The last tick's words aged by one tick, without those older than the timeout or of
        closed slots (``open_ [B, L]``; the same for every agent of an environment)."""
        w = self.word
        age = _AGE_MAX - (w & _AGE_MAX) + 1
        ok = (w >= 0) & (age <= self.cfg.bid_timeout_ticks) & open_[:, None, :]
        return torch.where(ok, w - 1, -1)

    def _claims(
        self, best: torch.Tensor, bids: torch.Tensor, values: torch.Tensor,
        open_: torch.Tensor, active: torch.Tensor,
    ) -> None:  # fmt: skip
        """Release and bid (``auction.AgentAuction.round``) for the active agents."""
        B, N, L = best.shape
        me = torch.arange(N)[None, :].expand(B, N)
        key = torch.where(best >= 0, best >> AGE_BITS, -1)  # [B, N, L]
        c = self.claim.clamp_min(0)[..., None]
        held = self.claim >= 0
        own = self.claim_bid * KEY_BASE + (KEY_BASE - 1 - me)
        v_now = values.gather(2, c).squeeze(-1)
        drop = held & (
            ((v_now - self.claim_value).abs() > self.cfg.revalue_tol * self.claim_value)
            | ~open_.gather(1, self.claim.clamp_min(0))
            | (bids.gather(2, c).squeeze(-1) <= 0)
            | (key.gather(2, c).squeeze(-1) > own)
        )
        claim = torch.where(drop, -1, self.claim)
        mine = torch.where(bids > 0, bids * KEY_BASE + (KEY_BASE - 1 - me[..., None]), -1)
        can = (mine > key) & open_[:, None, :]
        pick = torch.where(can, bids, -1).argmax(-1)  # the first of the highest bids
        new = (claim < 0) & can.any(-1)
        claim = torch.where(new, pick, claim)
        bid = torch.where(new, bids.gather(2, pick[..., None]).squeeze(-1), self.claim_bid)
        val = torch.where(new, values.gather(2, pick[..., None]).squeeze(-1), self.claim_value)
        held = claim >= 0
        word = best.clone()
        mine_w = pack(bid, me, torch.zeros_like(bid))
        b, i = torch.nonzero(held & active, as_tuple=True)
        word[b, i, claim[b, i]] = mine_w[b, i]
        act = active[..., None]
        self.word = torch.where(act, word, self.word)
        self.claim = torch.where(active, claim, self.claim)
        self.claim_bid = torch.where(active & held, bid, torch.where(active, 0, self.claim_bid))
        self.claim_value = torch.where(active & held, val, torch.where(active, 0.0, self.claim_value))  # fmt: skip

    def _goals(self, obs: Obs) -> tuple[torch.Tensor, torch.Tensor]:
        """Parking points ``[B, N, n]`` of the claims (``auction.park_point``)."""
        K, J = self.env_cfg.n_kinds, self.cfg.slots_per_kind
        B, N = self.claim.shape
        cpos = obs.consumer_pos.double().cpu()
        radius = obs.consumer_radius.double().cpu()
        has = (self.claim >= 0) & obs.active.cpu()
        c = self.claim.clamp_min(0)
        m, off = c // (K * J), c % (K * J)
        held = self.word.reshape(B, N, -1, K * J) >= 0  # [B, N, M, K J]
        held = held.gather(2, m[..., None, None].expand(B, N, 1, K * J)).squeeze(2)
        held = held | (torch.arange(K * J) == off[..., None])
        n = held.sum(-1)
        rank = (held & (torch.arange(K * J) < off[..., None])).sum(-1)
        centre = cpos.gather(1, m[..., None].expand(B, N, cpos.shape[-1]))
        ang = 2 * math.pi * rank.double() / n.double()
        ring = self.cfg.park_radius * radius.gather(1, m)
        goal = centre.clone()
        goal[..., 0] += torch.where(n > 1, ring * ang.cos(), 0.0)
        goal[..., 1] += torch.where(n > 1, ring * ang.sin(), 0.0)
        return goal, has

    def agreed(self, active: torch.Tensor) -> torch.Tensor:
        """``[B]`` whether the tables are converged: every active agent's table holds the same
        winners and bids, and each winner claims the slot it wins (a conflict-free
        assignment)."""
        key = torch.where(self.word >= 0, self.word >> AGE_BITS, -1)
        act = active.cpu()
        first = act.long().argmax(-1)  # [B]
        ref = key[torch.arange(key.shape[0]), first]  # [B, L]
        same = ((key == ref[:, None]) | ~act[..., None]).all(-1).all(-1)
        _, win, _ = unpack(ref)
        B, L = ref.shape
        claim_of = self.claim.gather(1, win.clamp_min(0))  # [B, L]
        ok = (win < 0) | (claim_of == torch.arange(L))
        return same & ok.all(-1)
