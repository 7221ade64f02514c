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

from lgtc.control.auction import (
    AGE_BITS,
    BID_SCALE,
    KEY_BASE,
    MAX_BID,
    PARK_MAX,
    PARK_SPACING,
    AuctionConfig,
)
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
    flat = demand.reshape(B, M * K)
    open_ = (flat > cfg.tol).repeat_interleave(J, dim=1)  # [B, L]
    mk = torch.nonzero((flat > cfg.tol).any(0)).squeeze(-1)  # the (m, k) open somewhere
    j = torch.arange(J, dtype=torch.float64)
    so = supply[:, :, mk % K, None]  # [B, N, P, 1]
    v = (flat[:, None, mk, None] - j * so).clamp_min(0.0)  # [B, N, P, J]
    v = torch.minimum(v, so)
    dist = sq_dist(consumer_pos[:, None], pos[:, :, None]).sqrt()  # [B, N, M]
    score = v / (1.0 + cfg.travel_weight * dist[:, :, mk // K, None])
    if bool((score * BID_SCALE >= MAX_BID).any()):
        raise ValueError(
            f"a score of {float(score.max())!r} is invalid: accepted values are < 2^10"
        )
    cols = (mk[:, None] * J + torch.arange(J)).reshape(-1)  # [P J]
    bids = torch.zeros(B, N, M * K * J, dtype=torch.long)
    bids[:, :, cols] = torch.where(v > cfg.tol, (score * BID_SCALE).floor().long(), 0).reshape(
        B, N, -1
    )
    values = torch.zeros(B, N, M * K * J, dtype=torch.float64)
    values[:, :, cols] = v.reshape(B, N, -1)
    return bids, values, open_


def sq_dist(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``|x - y|^2`` over the last axis, summed coordinate by coordinate in order (the same
    float64 value as NumPy's sum of a short axis; a reduction over a tiny axis is slow)."""
    d = x - y
    out = d[..., 0] * d[..., 0]
    for c in range(1, d.shape[-1]):
        out = out + d[..., c] * d[..., c]
    return out


def inbox(
    pos: torch.Tensor, sent_pos: torch.Tensor, S: torch.Tensor, active: torch.Tensor,
    sent: torch.Tensor, k: int | None,
) -> torch.Tensor:  # fmt: skip
    """``[B, N, k']`` the senders each agent merges (-1: none): its neighbours in ``S``, the
    ``k`` nearest (ties to the lower index; all if None) by the position each message carries
    (``sent_pos [B, N, n]``, where the sender was when it sent) from the receiver's ``pos``.
    The order within a row is not the distance's (the merge does not depend on it). Only
    the senders that sent on the previous tick (``sent [B, N]``) count."""
    B, N, _ = pos.shape
    nb = (S > 0) & (active & sent)[:, None, :] & active[:, :, None]
    nb &= ~torch.eye(N, dtype=torch.bool, device=pos.device)
    kk = N - 1 if k is None else min(k, N - 1)
    if kk == 0:
        return torch.full((B, N, 0), -1, dtype=torch.long)
    if kk < N - 1:  # the k nearest: all closer than the k-th distance, then its ties by index
        d2 = torch.where(nb, sq_dist(sent_pos[:, None, :, :], pos[:, :, None, :]), math.inf)
        kth = d2.topk(kk, dim=-1, largest=False).values[..., -1:]  # [B, N, 1]
        eq = d2 == kth
        need = kk - (d2 < kth).sum(-1, keepdim=True)
        nb = nb & ((d2 < kth) | (eq & (eq.cumsum(-1) <= need)))
    score = nb * (N - torch.arange(N, dtype=torch.float32))  # the chosen, lower index first
    val, idx = score.topk(kk, dim=-1)
    return torch.where(val > 0, idx, -1)


def merge(sent: torch.Tensor, senders: torch.Tensor, sent_claim: torch.Tensor) -> torch.Tensor:
    """The max-consensus of every agent's slots: ``sent [B, N, L]`` the words as received
    (aged, filtered), ``senders [B, N, k]``, ``sent_claim [B, N]`` the slot each sender's
    message claims (-1: none); the receiver's own word is ``sent`` too. Left out of a
    receiver's max: the entries that name itself (its claim is its own word) and those that
    name a sender of its inbox on a slot that sender's message does not claim (released).
    Only the slots with an entry somewhere are reduced (the others stay empty)."""
    B, N, _L = sent.shape
    k = senders.shape[-1]
    cols = torch.nonzero((sent >= 0).any(1).any(0)).squeeze(-1)  # slots with any entry
    out = torch.full_like(sent, -1)
    if cols.numel() == 0:
        return out
    s = torch.cat([sent[:, :, cols], torch.full((B, 1, len(cols)), -1, dtype=torch.long)], 1)
    src = torch.where(senders >= 0, senders, N)  # -1 -> the empty row N
    b = torch.arange(B)[:, None, None]
    best = s[:, :N].clone()
    step = max(1, _CHUNK // max(1, B * k * len(cols)))
    for a in range(0, N if k else 0, step):
        got = s[b, src[:, a : a + step]]  # [B, c, k, L']
        best[:, a : a + step] = torch.maximum(got.amax(2), best[:, a : a + step])
    out[:, :, cols] = _authority(best, s, src, cols, sent_claim)
    return out


def _winner(word: torch.Tensor) -> torch.Tensor:
    """The winner a word names (meaningless where empty)."""
    return KEY_BASE - 1 - (word >> AGE_BITS) % KEY_BASE


def _authority(
    best: torch.Tensor, s: torch.Tensor, src: torch.Tensor, cols: torch.Tensor,
    sent_claim: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    """Where the max names the receiver itself, or a sender of its inbox on a slot the
    sender's message does not claim, the max over the entries that pass both rules instead;
    ``s [B, N + 1, L']`` the received words of the columns ``cols`` (row N empty), ``src
    [B, N, k]`` (N: no sender)."""
    B, N, _ = best.shape
    w = _winner(best).clamp(0, N - 1)
    me = torch.arange(N)[None, :, None]
    claim_w = sent_claim.gather(1, w.reshape(B, -1)).reshape(w.shape)
    suspect = (best >= 0) & ((w == me) | (claim_w != cols))
    b, i, c = torch.nonzero(suspect, as_tuple=True)
    if b.numel() == 0:
        return best
    heard = src[b, i]  # [P, k]
    named = w[b, i, c]
    keep = (named == i) | (heard == named[:, None]).any(-1)
    b, i, c = b[keep], i[keep], c[keep]
    if b.numel() == 0:
        return best
    frm = torch.cat([i[:, None], src[b, i]], dim=1)  # [P, 1 + k]
    got = s[b[:, None], frm, c[:, None]]  # [P, 1 + k]
    gw = _winner(got)
    in_box = (gw[:, :, None] == frm[:, None, 1:]).any(-1)  # the named winner sent to i
    released = in_box & (sent_claim[b[:, None], gw.clamp(0, N - 1)] != cols[c][:, None])
    ok = (got >= 0) & (gw != i[:, None]) & ~released
    best[b, i, c] = torch.where(ok, got, -1).amax(-1)
    return best


class AuctionPolicy:
    """Callable policy ``(env, obs) -> actions[B, N, n]``: one auction round per call, then
    P control to the won consumer's parking point (``auction.park_point``). ``env`` is read
    only for its step counter (a new episode clears the tables) and, when the observation does
    not carry ``consumer_demand0``, the persistent kinds' initial demand (as the heuristic:
    a consumer's demand is broadcast at the start). See the module docstring."""

    def __init__(self, env_cfg: EnvConfig, cfg: AuctionConfig | None = None) -> None:
        self.env_cfg = env_cfg
        c = cfg if cfg is not None else AuctionConfig()
        self.cfg = c.resolved(env_cfg.n_agents, env_cfg.n_consumers, env_cfg.n_kinds)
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
        self.sent_pos = torch.zeros(B, N, self.env_cfg.dim, dtype=torch.float64)
        self.has_sent = torch.zeros(B, N, dtype=torch.bool)
        self.sent_claim = torch.full((B, N), -1, dtype=torch.long)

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
        self.has_sent &= ~new_episode[:, None]
        senders = inbox(pos, self.sent_pos, obs.S.cpu(), active, self.has_sent, self.cfg.inbox_size)
        best = merge(self._as_received(open_), senders, self.sent_claim)
        self._claims(best, bids, values, open_, active)
        self.sent_pos = torch.where(active[..., None], pos, self.sent_pos)
        self.has_sent = active.clone()
        self.sent_claim = torch.where(active, self.claim, -1)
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
        B, N, _L = best.shape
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
        r = radius.gather(1, m)
        need = PARK_SPACING / (2 * torch.sin(math.pi / n.clamp_min(2).double()))
        ring = torch.minimum(torch.maximum(self.cfg.park_radius * r, need), PARK_MAX * r)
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
        _, win, _ = unpack(self.word[torch.arange(key.shape[0]), first])
        _B, L = ref.shape
        claim_of = self.claim.gather(1, win.clamp_min(0))  # [B, L]
        ok = (win < 0) | (claim_of == torch.arange(L))
        return same & ok.all(-1)
