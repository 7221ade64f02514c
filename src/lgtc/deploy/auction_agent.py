"""The consensus auction in an agent process of ``lgtc deploy sim --method auction``
(docs/deploy.md §2): ``lgtc.control.auction.AgentAuction`` over the runtime's messages, P
control to the won consumer's parking point, then the same local CBF filter (pure NumPy).

Per tick the agent sends ``[p_i(t), bid, winner, age]``: its position now and its bid table as
its last round left it (the tables "its neighbours broadcast on the previous tick" of the
batched ``AuctionPolicy``); it gathers its neighbours' messages of this tick as for the
network (the same wait, loss, latency and stale-message rule), merges their tables in one
auction round, and steers with the neighbours' current positions in the filter. A stale
message's table is merged as it was received.
"""

from __future__ import annotations

import numpy as np

from lgtc.control.auction import AgentAuction, AuctionConfig, Message


class AuctionAgent:
    """One agent's auction state across ticks (a new episode or a landing starts afresh)."""

    def __init__(self, me: int, n_consumers: int, n_kinds: int, cfg: AuctionConfig,
                 kind_mode: np.ndarray, v_max: float) -> None:  # fmt: skip
        self.me, self.M, self.K, self.cfg = me, n_consumers, n_kinds, cfg
        self.persistent = np.asarray(kind_mode) == 1
        self.v_max = v_max
        self.reset()

    def reset(self) -> None:
        self.core = AgentAuction(self.me, self.M, self.K, self.cfg)

    @property
    def slots(self) -> int:
        return self.cfg.n_slots(self.M, self.K)

    def message(self, pos: np.ndarray) -> np.ndarray:
        """``[n + 3 L]`` float64: the position now, the table as the last round left it."""
        c = self.core
        return np.concatenate([np.asarray(pos, np.float64), c.bid, c.winner, c.age]).astype(np.float64)  # fmt: skip

    def decode(self, sender: int, data: np.ndarray, n: int) -> Message:
        L = self.slots
        d = np.asarray(data, np.float64)
        if d.shape != (n + 3 * L,):
            raise ValueError(f"an auction message of {d.shape[0]} floats: expected n + 3 L = {n + 3 * L}")  # fmt: skip
        ints = np.rint(d[n:]).astype(np.int64)
        return Message(sender, d[:n].copy(), ints[:L], ints[L : 2 * L], ints[2 * L :])

    def command(self, pos, supply, consumer_pos, consumer_radius, outstanding, demand0,
                inbox: list[Message]) -> tuple[np.ndarray, int]:  # fmt: skip
        """One auction round and the P control to the claim's parking point: ``(u [n], won
        consumer or -1)``. The demand allocated is the outstanding one on instantaneous kinds
        and the initial one ``demand0 [M, K]`` on persistent kinds (docs/semantics.md §3)."""
        demand = np.where(self.persistent[None], demand0, outstanding).astype(np.float64)
        won, _ = self.core.tick(pos, supply, consumer_pos, demand, inbox)
        goal = self.core.goal(np.asarray(consumer_pos, np.float64), np.asarray(consumer_radius))
        pos = np.asarray(pos, np.float64)
        if goal is None:
            return np.zeros_like(pos), won
        u = self.cfg.gain * (goal - pos)
        speed = float(np.sqrt(u @ u))
        return u * (self.v_max / max(speed, self.v_max)), won
