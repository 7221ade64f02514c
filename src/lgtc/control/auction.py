"""A decentralized consensus auction for Eq. QP's allocation (CBAA, Choi, Brunet and How,
IEEE T-RO 2009; docs/auction.md), the per-agent core: pure NumPy, no torch, so that a robot's
process runs it (``lgtc.control.auction_policy`` is the batched, vectorised form for the
environment; the same rules, tested equal).

Tasks are *slots* ``l = (m, k, j)``: the ``j``-th agent bringing kind ``k`` to consumer ``m``
(``j < AuctionConfig.slots_per_kind``), so a consumer that demands several kinds, or more of
one kind than one agent carries, gets several agents. Agent ``i`` values slot ``(m, k, j)`` at
its marginal contribution ``v = clip(r_mk - j so_ik, 0, so_ik)`` (``r`` the demand Eq. QP
allocates: the open instantaneous demand, the full persistent demand ``de0``), and bids the
score ``v / (1 + travel_weight |p_i - d_m|)``, quantized to an integer (``BID_SCALE``), so
that every comparison is exact.

Each agent keeps a table per slot: the winning bid, the winner's index and the entry's age
(ticks since the winner last asserted it). One tick is one message round (``tick``):

1. *merge* (max-consensus): per slot, the best of its own entry and its inbox's entries (the
   ``inbox_size`` nearest senders), each aged by one tick; "best" is the highest bid, ties to
   the lower winner index, and the entry's age the least among those holding it. Entries
   older than ``bid_timeout_ticks`` (a winner that vanished), of a slot whose consumer no
   longer requires its kind (served), naming the agent itself (its own claim is its own
   word), or naming a sender of the inbox whose own message does not claim that slot (it
   released it) are dropped;
2. *release*: an agent whose claim is outbid, closed, no longer worth anything to it, or
   whose value changed by more than ``revalue_tol`` (its supply drained, the demand changed),
   drops it;
3. *bid*: an agent without a claim claims the slot of its highest bid among those it outbids
   (ties to the lower slot), and asserts it (age 0).

With fixed bids on a static connected graph this is CBAA: it converges to a conflict-free
assignment within ``diameter x slots`` ticks, the centralized sequential greedy allocation of
the same bids (``greedy_allocation``); docs/auction.md says where the multi-kind demand
departs from the proof's conditions and what holds then.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from lgtc.validation import is_int, is_number, requirer

#: Scores are quantized to integers ``floor(score * BID_SCALE)`` (exact comparisons).
BID_SCALE = 2**20
#: A table entry's key ``bid * KEY_BASE + (KEY_BASE - 1 - winner)``: the larger key wins, so the
#: higher bid wins and equal bids go to the lower index. Agents' indices are below it.
KEY_BASE = 2**20
#: Bids must stay below this (a score of 2^10, far above any supply): the batched form packs
#: ``(key, age)`` into one int64 word (``lgtc.control.auction_policy``).
MAX_BID = 2**30
#: Bits of the age in that word; ``bid_timeout_ticks`` is below ``2^AGE_BITS - 1``.
AGE_BITS = 8
MAX_TIMEOUT = 2**AGE_BITS - 2
#: The winners of one consumer park this far apart on their ring (the CBF's safety distance),
#: the ring within ``PARK_MAX`` of the consumer's radius.
PARK_SPACING = 0.11
PARK_MAX = 0.9
_require = requirer("AuctionConfig")


@dataclass(frozen=True)
class AuctionConfig:
    """The consensus auction's rules (docs/auction.md)."""

    slots_per_kind: int | None = None
    """Agents each consumer may win per kind it demands (slot ``j`` is worth ``clip(r - j so,
    0, so)`` to an agent carrying ``so``); 1: one agent per (consumer, kind). None: from the
    team's sizes, ``max(2, ceil(2 N / (M K)))`` slots (twice as many slots as agents: a
    small supply per agent needs several per kind), see ``resolved``."""
    travel_weight: float = 1.0
    """Score = value / (1 + travel_weight * distance): how much a far consumer's bid is
    discounted (0: distance ignored)."""
    bid_timeout_ticks: int = 30
    """An entry whose winner has not asserted it for more ticks is dropped (a vanished
    neighbour's bids time out). Must exceed the inbox graph's diameter in hops, else far agents
    forget live claims."""
    inbox_size: int | None = 16
    """Messages each agent merges per tick: those of its ``inbox_size`` nearest senders (ties
    to the lower index); None: every neighbour's (costs O(N) per agent at large N)."""
    revalue_tol: float = 0.25
    """An agent drops its claim when the slot's value to it has changed by more than this
    fraction of the value it bid with (a drain, a demand change; a slow discharge does not
    re-auction the team every tick)."""
    tol: float = 1e-6
    """Demand and value at or below this are treated as zero (nothing to bid on)."""
    park_radius: float = 0.6
    """Where the winners of one consumer park: on a ring of this fraction of its radius
    (the only winner: at the centre), ordered by slot."""
    gain: float = 10.0
    """Proportional gain (1/s) of the motion to the parking point; gain * dt <= 1."""

    def __post_init__(self) -> None:
        _require(
            self.slots_per_kind is None or (is_int(self.slots_per_kind) and self.slots_per_kind >= 1),
            "slots_per_kind", "None or integers >= 1", self.slots_per_kind,
        )  # fmt: skip
        _require(
            is_number(self.travel_weight) and self.travel_weight >= 0,
            "travel_weight", "finite numbers >= 0", self.travel_weight,
        )  # fmt: skip
        _require(
            is_int(self.bid_timeout_ticks) and 1 <= self.bid_timeout_ticks <= MAX_TIMEOUT,
            "bid_timeout_ticks", f"integers in [1, {MAX_TIMEOUT}]", self.bid_timeout_ticks,
        )  # fmt: skip
        _require(
            self.inbox_size is None or (is_int(self.inbox_size) and self.inbox_size >= 1),
            "inbox_size", "None or integers >= 1", self.inbox_size,
        )  # fmt: skip
        _require(
            is_number(self.revalue_tol) and self.revalue_tol >= 0,
            "revalue_tol", "finite numbers >= 0", self.revalue_tol,
        )  # fmt: skip
        _require(is_number(self.tol) and self.tol >= 0, "tol", "finite numbers >= 0", self.tol)
        _require(
            is_number(self.park_radius) and 0 <= self.park_radius < 1,
            "park_radius", "numbers in [0, 1)", self.park_radius,
        )  # fmt: skip
        _require(is_number(self.gain) and self.gain > 0, "gain", "finite numbers > 0", self.gain)

    def resolved(self, n_agents: int, n_consumers: int, n_kinds: int) -> AuctionConfig:
        """This config with ``slots_per_kind`` set (its default from the sizes if None): every
        agent of a team must use the same."""
        if self.slots_per_kind is not None:
            return self
        J = max(2, math.ceil(2 * n_agents / (n_consumers * n_kinds)))
        return replace(self, slots_per_kind=J)

    def n_slots(self, n_consumers: int, n_kinds: int) -> int:
        """``L = M K J``, the slots of the tables (``slots_per_kind`` resolved)."""
        if self.slots_per_kind is None:
            raise ValueError(
                "AuctionConfig.slots_per_kind=None is invalid here: accepted values are "
                "integers >= 1 (AuctionConfig.resolved sets it from the team's sizes)"
            )
        return n_consumers * n_kinds * self.slots_per_kind


def slot_values(supply: np.ndarray, demand: np.ndarray, J: int) -> np.ndarray:
    """``v [..., M K J]``: slot ``(m, k, j)``'s value ``clip(r_mk - j so_k, 0, so_k)`` to an
    agent of supply ``so [..., K]`` against the allocated demand ``r [M, K]``."""
    j = np.arange(J, dtype=np.float64)
    so = supply[..., None, :, None]  # [..., 1, K, 1]
    v = np.clip(demand[..., None] - j * so, 0.0, None)
    return np.minimum(v, so).reshape(*supply.shape[:-1], -1)


def quantize(score: np.ndarray) -> np.ndarray:
    """Integer bids ``floor(score * BID_SCALE)`` (int64)."""
    if np.any(score * BID_SCALE >= MAX_BID):
        raise ValueError(f"a score of {score.max()!r} is invalid: accepted values are < 2^10")
    return np.floor(score * BID_SCALE).astype(np.int64)


def slot_bids(
    pos: np.ndarray, supply: np.ndarray, consumer_pos: np.ndarray, demand: np.ndarray,
    cfg: AuctionConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """One agent's ``(bids [L] int64, values [L], open [L] bool)``: ``open`` where the
    consumer still requires the slot's kind (``demand > tol``), ``bids`` 0 where the value is
    at most ``tol``. ``pos [n]``, ``supply [K]``, ``consumer_pos [M, n]``, ``demand [M, K]``."""
    J = cfg.slots_per_kind
    _M, K = demand.shape
    v = slot_values(supply, demand, J)  # [L]
    diff = consumer_pos - pos  # [M, n]
    sq = diff[:, 0] * diff[:, 0]
    for c in range(1, diff.shape[1]):
        sq = sq + diff[:, c] * diff[:, c]
    dist = np.sqrt(sq)  # [M]
    score = v / np.repeat(1.0 + cfg.travel_weight * dist, K * J)
    bids = np.where(v > cfg.tol, quantize(score), 0)
    open_ = np.repeat(demand.reshape(-1) > cfg.tol, J)
    return bids, v, open_


@dataclass(frozen=True)
class Message:
    """What an agent broadcasts each tick: its table, its index and position."""

    sender: int
    pos: np.ndarray
    """[n] float64, the sender's position (the inbox keeps the nearest senders)."""
    bid: np.ndarray
    """[L] int64 winning bid per slot (0: none)."""
    winner: np.ndarray
    """[L] int64 winner per slot (-1: none)."""
    age: np.ndarray
    """[L] int64 ticks since the winner asserted the entry."""

    def to_bytes(self) -> bytes:
        """``<sender:i4><n:i4><L:i4>`` then pos (f8), bid (i8), winner (i4), age (i2)."""
        head = struct.pack("<iii", self.sender, len(self.pos), len(self.bid))
        parts = (self.pos.astype("<f8"), self.bid.astype("<i8"), self.winner.astype("<i4"),
                 np.minimum(self.age, 2**15 - 1).astype("<i2"))  # fmt: skip
        return head + b"".join(p.tobytes() for p in parts)

    @staticmethod
    def from_bytes(data: bytes) -> Message:
        sender, n, L = struct.unpack_from("<iii", data)
        want = 12 + 8 * n + L * (8 + 4 + 2)
        if len(data) != want:
            raise ValueError(f"message of {len(data)} bytes is invalid: expected {want}")
        o = 12
        pos = np.frombuffer(data, "<f8", n, o).astype(np.float64)
        bid = np.frombuffer(data, "<i8", L, o + 8 * n).astype(np.int64)
        win = np.frombuffer(data, "<i4", L, o + 8 * n + 8 * L).astype(np.int64)
        age = np.frombuffer(data, "<i2", L, o + 8 * n + 12 * L).astype(np.int64)
        return Message(sender, pos, bid, win, age)

    def to_dict(self) -> dict:
        return {"sender": self.sender, "pos": self.pos.tolist(), "bid": self.bid.tolist(),
                "winner": self.winner.tolist(), "age": self.age.tolist()}  # fmt: skip

    @staticmethod
    def from_dict(d: dict) -> Message:
        return Message(int(d["sender"]), np.asarray(d["pos"], np.float64),
                       *(np.asarray(d[k], np.int64) for k in ("bid", "winner", "age")))  # fmt: skip

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


def entry_keys(bid: np.ndarray, winner: np.ndarray) -> np.ndarray:
    """Keys of table entries (``KEY_BASE``); -1 where empty."""
    return np.where(winner >= 0, bid * KEY_BASE + (KEY_BASE - 1 - winner), -1)


def select_inbox(pos: np.ndarray, inbox: Sequence[Message], k: int | None) -> list[Message]:
    """The ``k`` messages of the nearest senders (ties to the lower index); all if None."""
    if k is None or len(inbox) <= k:
        return list(inbox)
    d2 = np.array([_sq(m.pos - pos) for m in inbox])
    order = np.lexsort((np.array([m.sender for m in inbox]), d2))
    return [inbox[o] for o in order[:k]]


def _sq(d: np.ndarray) -> float:
    """``|d|^2`` summed coordinate by coordinate in order (the batched form's float64)."""
    out = d[0] * d[0]
    for c in range(1, len(d)):
        out = out + d[c] * d[c]
    return float(out)


class AgentAuction:
    """One agent's auction state and rules (module docstring). ``tick`` once per message
    round with what the agent knows; it returns the consumer it won (-1: none) and the message
    to broadcast."""

    def __init__(self, index: int, n_consumers: int, n_kinds: int, cfg: AuctionConfig) -> None:
        for name, v, lo in (("index", index, 0), ("n_consumers", n_consumers, 1), ("n_kinds", n_kinds, 1)):  # fmt: skip
            if not (is_int(v) and v >= lo):
                raise ValueError(f"{name}={v!r} is invalid: accepted values are integers >= {lo}")
        if index >= KEY_BASE:
            raise ValueError(f"index={index!r} is invalid: accepted values are < {KEY_BASE}")
        self.index, self.M, self.K, self.cfg = index, n_consumers, n_kinds, cfg
        L = cfg.n_slots(n_consumers, n_kinds)
        self.bid = np.zeros(L, np.int64)
        self.winner = np.full(L, -1, np.int64)
        self.age = np.zeros(L, np.int64)
        self.claim, self.claim_bid, self.claim_value = -1, 0, 0.0
        self.pos = np.zeros(0)

    @property
    def consumer(self) -> int:
        """The consumer of the agent's claim, -1 without one."""
        return -1 if self.claim < 0 else self.claim // (self.K * self.cfg.slots_per_kind)

    def message(self) -> Message:
        return Message(self.index, self.pos.copy(), self.bid.copy(), self.winner.copy(),
                       self.age.copy())  # fmt: skip

    def tick(
        self, own_pos: np.ndarray, own_supply: np.ndarray, consumer_pos: np.ndarray,
        demand: np.ndarray, inbox: Sequence[Message],
    ) -> tuple[int, Message]:  # fmt: skip
        """One message round. ``own_pos [n]``, ``own_supply [K]``, ``consumer_pos [M, n]``,
        ``demand [M, K]`` (the demand allocated: open instantaneous, full persistent; as
        observed), ``inbox``: the neighbours' messages of the previous tick. Returns ``(won
        consumer or -1, message)``."""
        self.pos = np.asarray(own_pos, np.float64)
        demand = np.asarray(demand, np.float64)
        if demand.shape != (self.M, self.K):
            raise ValueError(f"demand has shape {demand.shape}: expected {(self.M, self.K)}")
        bids, values, open_ = slot_bids(
            self.pos, np.asarray(own_supply, np.float64), np.asarray(consumer_pos, np.float64),
            demand, self.cfg,
        )  # fmt: skip
        revalued = self.claim >= 0 and abs(values[self.claim] - self.claim_value) > (
            self.cfg.revalue_tol * self.claim_value
        )
        self.round(bids, open_, bool(revalued), select_inbox(self.pos, inbox, self.cfg.inbox_size))
        if self.claim >= 0 and self.claim_value == 0.0:
            self.claim_value = float(values[self.claim])
        return self.consumer, self.message()

    def round(
        self, bids: np.ndarray, open_: np.ndarray, revalued: bool, inbox: Sequence[Message]
    ) -> None:
        """The auction's round on given integer ``bids [L]`` (0: no bid), ``open_ [L]`` (the
        slots still required) and an already selected inbox: merge, release, bid."""
        T, i = self.cfg.bid_timeout_ticks, self.index
        keys = [entry_keys(self.bid, self.winner)] + [entry_keys(m.bid, m.winner) for m in inbox]
        ages = [self.age + 1] + [m.age + 1 for m in inbox]
        key, age = np.stack(keys), np.stack(ages)  # [1 + k, L]
        winner = np.where(key >= 0, KEY_BASE - 1 - key % KEY_BASE, -1)
        retracted = np.zeros_like(key, dtype=bool)  # a heard winner's own word overrides
        for m in inbox:
            retracted |= (winner == m.sender) & (m.winner != m.sender)
        key = np.where((age > T) | ~open_ | (winner == i) | retracted, -1, key)
        best = key.max(0)
        best_age = np.where(key == best, age, np.iinfo(np.int64).max).min(0)
        self.bid = np.where(best >= 0, best // KEY_BASE, 0)
        self.winner = np.where(best >= 0, KEY_BASE - 1 - best % KEY_BASE, -1)
        self.age = np.where(best >= 0, best_age, 0)
        c = self.claim
        own = self.claim_bid * KEY_BASE + (KEY_BASE - 1 - i)
        if c >= 0 and (revalued or not open_[c] or bids[c] <= 0 or best[c] > own):
            self.claim, self.claim_bid, self.claim_value = -1, 0, 0.0
        if self.claim < 0:
            mine = np.where(bids > 0, bids * KEY_BASE + (KEY_BASE - 1 - i), -1)
            can = (mine > best) & open_
            if can.any():
                self.claim = int(np.argmax(np.where(can, bids, -1)))
                self.claim_bid, self.claim_value = int(bids[self.claim]), 0.0
        if self.claim >= 0:
            self.bid[self.claim], self.winner[self.claim] = self.claim_bid, i
            self.age[self.claim] = 0

    def goal(self, consumer_pos: np.ndarray, consumer_radius: np.ndarray) -> np.ndarray | None:
        """Where the agent parks at its won consumer (``park_point``), None without a claim."""
        if self.claim < 0:
            return None
        return park_point(self.claim, self.winner, self.K * self.cfg.slots_per_kind,
                          consumer_pos, consumer_radius, self.cfg.park_radius)  # fmt: skip


def park_point(
    claim: int, winner: np.ndarray, per_consumer: int, consumer_pos: np.ndarray,
    consumer_radius: np.ndarray, park_radius: float,
) -> np.ndarray:  # fmt: skip
    """The winners of a consumer's slots (in the agent's table) park on a ring of radius
    ``park_radius R_m`` in slot order (one winner: the centre): the claim's point."""
    m = claim // per_consumer
    held = winner[m * per_consumer : (m + 1) * per_consumer] >= 0
    held[claim - m * per_consumer] = True
    n, rank = int(held.sum()), int(held[: claim - m * per_consumer].sum())
    centre = np.asarray(consumer_pos[m], np.float64)
    if n == 1:
        return centre.copy()
    ang = 2 * np.pi * rank / n
    off = np.zeros_like(centre)
    off[0], off[1] = np.cos(ang), np.sin(ang)
    return centre + ring_radius(n, float(consumer_radius[m]), park_radius) * off


def ring_radius(n: int, radius: float, park_radius: float) -> float:
    """The parking ring of ``n >= 2`` winners: ``park_radius R``, widened so that neighbours
    on it are ``PARK_SPACING`` apart, at most ``PARK_MAX R`` (inside the area)."""
    need = PARK_SPACING / (2 * np.sin(np.pi / n))
    return float(min(max(park_radius * radius, need), PARK_MAX * radius))


def greedy_allocation(bids: np.ndarray) -> np.ndarray:
    """The centralized sequential greedy allocation of integer ``bids [N, L]`` (0: none):
    repeatedly the highest remaining bid wins (ties to the lower agent, then the lower slot),
    its agent and slot leave. Returns each agent's slot ``[N]`` (-1: none)."""
    b = np.array(bids, dtype=np.int64)
    N, _L = b.shape
    out = np.full(N, -1, np.int64)
    while (b > 0).any():
        top = b.max()
        i, slot = np.argwhere(b == top)[0]  # row-major: lowest agent, then lowest slot
        out[i] = slot
        b[i, :] = 0
        b[:, slot] = 0
    return out
