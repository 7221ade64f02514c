"""One agent's process of the decentralized runtime: ``python -m lgtc.deploy.agent AGENT_JSON I``
(``--standby``: import the libraries, then wait for a line ``go`` on stdin before starting; the
supervisor's spare for a ``rejoin`` fault).

Per tick (docs/deploy.md): read the tick, the pose and the supply; for each of the ``U``
rounds, compute the message with the exported message graph and publish it, gather the
neighbours' messages of this tick and round until every agent still heard from has sent (or
until the round's deadline), then run the step graph; filter the action with the local CBF
(own position and the neighbours' from their messages) and send the set-point.

Lost messages [choice]: a neighbour whose message of this tick did not arrive by the
deadline is represented by its last message if that is at most ``max_stale_ticks`` old (its
stale position, features and state: the CBF keeps avoiding it), otherwise it is dropped from
``S`` (the weights ``1 / deg`` are over the neighbours that remain). A sender is in range when
the position in its message is within ``C`` (the radio range); message loss and latency are
emulated at the receiver (``loss``: each message is dropped with that probability, seeded per
agent; ``latency_ms``: a message becomes available that long after it arrives).

The process imports no torch (onnxruntime, NumPy, Zenoh: the ``robot`` extra); the filter is
``lgtc.deploy.local_cbf``, the NumPy port of ``lgtc.control.cbf`` for one agent.

Every tick is logged as one JSON line in ``log_path`` (ages of the messages used, how many
were missing, compute time, when the set-point left relative to the tick's start, the
set-point, the process's CPU time since the previous record: Zenoh threads included).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class AgentSpec:
    """Everything an agent process needs (written as JSON by the supervisor)."""

    run: str
    """Run id of the Zenoh keys."""
    n_agents: int
    """N of the team (the roster an agent expects messages from at the start)."""
    export_dir: str
    """The exported policy (``lgtc export``)."""
    listen: tuple[str, ...]
    """Zenoh endpoints per agent (index i: agent i's), loopback."""
    connect: tuple[str, ...]
    """Endpoints every agent connects to (the simulator's)."""
    dt: float
    """Tick period (s)."""
    comm_radius: float
    """C: messages from senders farther than C are not heard."""
    exchange_ms: float = 20.0
    """Deadline of the message exchange, ms after the tick's start (split evenly over the U
    rounds)."""
    max_stale_ticks: int = 2
    """A missing message is replaced by the sender's last one if at most this many ticks old."""
    loss: float = 0.0
    """Probability that a received message is dropped (emulated loss)."""
    loss_burst: float | None = None
    """Mean length of a loss burst in messages (a Gilbert-Elliott chain per sender,
    ``lgtc.deploy.faults``); None: independent losses."""
    latency_ms: float = 0.0
    """Emulated one-way latency of the agent-to-agent messages."""
    seed: int = 0
    """Seed of the loss emulation (agent i uses seed + 7919 i)."""
    cbf: dict | None = field(default=None)
    """``CBFConfig`` fields of the local safety filter, or None: no filter."""
    lag_tau: float = 0.0
    """tau of the robots' velocity loop: > 0 filters the stopping points ``p + tau v`` (own
    velocity from the robot, the neighbours' from their messages; docs/deploy.md §4); 0: the
    positions (single integrators)."""
    log_dir: str = "."
    """Where ``agent_<i>.jsonl`` goes."""
    idle_timeout_s: float = 30.0
    """Exit when no tick arrives for this long (the simulator is gone)."""
    startup_timeout_s: float = 240.0
    """Exit when the first tick has not come this long after the agent is up (longer than the
    supervisor waits for the slowest agent, ``DeployConfig.startup_timeout_s``)."""
    allow_lan: bool = False
    """Allow non-loopback endpoints (a LAN deployment)."""
    method: str = "network"
    """'network': the exported graphs (``export_dir``); 'auction': the consensus auction
    (``lgtc.deploy.auction_agent``; ``auction`` and ``task`` are then needed)."""
    auction: dict | None = None
    """``AuctionConfig`` fields ('auction')."""
    task: dict | None = None
    """'auction': what a manifest would say of the task: ``dim``, ``n_kinds``,
    ``n_consumers``, ``kind_modes``, ``v_max``."""
    silent_ticks: int = 0
    """A neighbour silent for more than ``max_stale_ticks`` (out of ``S``) stays in the CBF
    filter for up to this many ticks after its last message, at its last position with the
    safety distance widened (``_margins``; a robot that misses its set-points stops,
    ``on_miss='stop'``, near where it last said it was); 0: dropped."""
    exchange_guard_ms: float | None = None
    """The 'tick' clock (``DeployConfig.clock``): the exchange's deadline is this long after the
    tick's start (its publication), in place of ``exchange_ms``; None: the wall clock."""

    @staticmethod
    def load(path: str | os.PathLike) -> AgentSpec:
        d = json.loads(Path(path).read_text())
        d["listen"], d["connect"] = tuple(d["listen"]), tuple(d["connect"])
        return AgentSpec(**d)


class Inbox:
    """The neighbours' latest messages as received (after emulated loss and latency)."""

    def __init__(self, me: int, loss: float, latency_s: float, seed: int,
                 burst: float | None = None) -> None:  # fmt: skip
        from lgtc.deploy.transport import unpack_msg

        self._unpack = unpack_msg
        self.me, self.loss, self.latency, self.burst = me, loss, latency_s, burst
        self.rng = np.random.default_rng(seed)
        self.links: dict = {}  # sender -> its GilbertElliott chain (bursty loss)
        self.cond = threading.Condition()
        self.latest: dict = {}  # sender -> MsgSample
        self.pending: list = []  # (available_at, MsgSample) under emulated latency
        self.lost = 0
        self.received = 0

    def on_sample(self, sample) -> None:
        m = self._unpack(sample.payload.to_bytes())
        if m.sender == self.me:
            return
        with self.cond:
            self.received += 1
            if self.loss > 0 and self._lost(m.sender):
                self.lost += 1
                return
            if self.latency > 0:
                self.pending.append((time.time() + self.latency, m))
            else:
                self._store(m)
            self.cond.notify_all()

    def _lost(self, sender: int) -> bool:
        if self.burst is None:
            return bool(self.rng.random() < self.loss)
        from lgtc.deploy.faults import GilbertElliott

        if sender not in self.links:
            self.links[sender] = GilbertElliott(self.loss, self.burst, self.rng)
        return self.links[sender].lost()

    def _store(self, m) -> None:
        prev = self.latest.get(m.sender)
        if prev is None or (m.episode, m.tick, m.round) > (prev.episode, prev.tick, prev.round):
            self.latest[m.sender] = m

    def _release(self, now: float) -> float | None:
        """Move the pending messages due by ``now``; the next due time (or None)."""
        keep, nxt = [], None
        for due, m in self.pending:
            if due <= now:
                self._store(m)
            else:
                keep.append((due, m))
                nxt = due if nxt is None else min(nxt, due)
        self.pending = keep
        return nxt

    def gather(self, episode: int, tick: int, rnd: int, expected: set[int], deadline: float,
               stop: threading.Event) -> tuple[dict, set[int]]:  # fmt: skip
        """Wait until every sender of ``expected`` has a message of (episode, tick, round), or
        until the wall-clock ``deadline``; ``(the latest message per sender, the senders whose
        message of this tick and round is in)``."""
        with self.cond:
            while True:
                now = time.time()
                nxt = self._release(now)
                fresh = {s for s, m in self.latest.items()
                         if (m.episode, m.tick, m.round) == (episode, tick, rnd)}  # fmt: skip
                if expected <= fresh or now >= deadline or stop.is_set():
                    return dict(self.latest), fresh
                wait = deadline - now if nxt is None else min(deadline, nxt) - now
                self.cond.wait(max(1e-4, min(wait, 0.05)))

    def reset(self, episode: int) -> None:
        """Forget the messages of the episodes before ``episode`` (those of ``episode`` that
        arrived before this agent saw its first tick stay: a faster sender's, the beacon)."""
        with self.cond:
            self.latest = {s: m for s, m in self.latest.items() if m.episode >= episode}
            self.pending = [(t, m) for t, m in self.pending if m.episode >= episode]


def _expected(others: set[int], heard: dict, where: dict, first: int, tick: int,
              pos: np.ndarray, spec: AgentSpec, v_max: float) -> set[int]:  # fmt: skip
    """The senders a round waits for: every other agent at the start of the episode; then
    those heard from within ``max_stale_ticks`` whose last known position could now be within
    ``C`` (both may have moved ``v_max dt`` per tick since)."""
    out = set()
    for s in others:
        last = heard.get(s)
        if last is None:
            if tick - first <= spec.max_stale_ticks:
                out.add(s)
            continue
        age = tick - last
        if age > spec.max_stale_ticks:
            continue
        reach = spec.comm_radius + 2 * v_max * spec.dt * (age + 1)
        if np.linalg.norm(where[s] - pos) <= reach:
            out.add(s)
    return out


def _neighbours(latest: dict, episode: int, tick: int, rnd: int, pos: np.ndarray, n: int,
                radius: float, max_stale: int) -> tuple[list, list[int]]:  # fmt: skip
    """The messages used this round: fresh, or stale up to ``max_stale`` ticks, from senders
    within ``radius``; ``(messages sorted by sender, their ages in ticks)``."""
    used, ages = [], []
    for s in sorted(latest):
        m = latest[s]
        if m.episode != episode:
            continue
        age = tick - m.tick
        fresh = age == 0 and m.round == rnd
        if not fresh and age > max_stale:
            continue
        if np.linalg.norm(m.data[:n].astype(np.float64) - pos) > radius:
            continue
        used.append(m)
        ages.append(age if fresh or age > 0 else 1)  # an older round of this tick: stale
    return used, ages


def run_agent(spec: AgentSpec, me: int) -> int:
    """The agent loop (see the module docstring); returns the exit code."""
    import zenoh

    from lgtc.deploy.onnx_agent import OnnxAgent
    from lgtc.deploy.robot import SimRobot
    from lgtc.deploy.transport import key, zenoh_config

    if spec.method == "auction":
        agent, man = None, {**spec.task, "state_dim": 0, "unfolds": 1, "broadcasts": []}
    else:
        agent = OnnxAgent(spec.export_dir, threads=1)
        man = agent.manifest
    n, K, F = man["dim"], man["n_kinds"], man["state_dim"]
    mode = np.asarray(man["kind_modes"], np.int64)
    cbf = None
    if spec.cbf is not None:
        from lgtc.control.cbf_config import CBFConfig

        cbf = CBFConfig(**spec.cbf)  # the supervisor's config (validated there and here)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    log_path = Path(spec.log_dir) / f"agent_{me}.jsonl"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    session = zenoh.open(zenoh_config([spec.listen[me]], list(spec.connect), spec.allow_lan))
    inbox = Inbox(me, spec.loss, spec.latency_ms / 1e3, spec.seed + 7919 * me, spec.loss_burst)
    robot = SimRobot(session, spec.run, me, n, K)
    subs = [
        session.declare_subscriber(key(spec.run, "msg", "*"), inbox.on_sample),  # type: ignore[arg-type]
        session.declare_subscriber(key(spec.run, "beacon"), inbox.on_sample),  # type: ignore[arg-type]
        session.declare_subscriber(key(spec.run, "stop"), lambda _s: (stop.set(), robot.wake())),
    ]
    prio = zenoh.Priority.REAL_TIME
    pub = session.declare_publisher(key(spec.run, "msg", me), express=True, priority=prio)
    ready = session.declare_publisher(key(spec.run, "ready", me), express=True)
    _warm_up(agent, cbf, n, K, F, mode)
    ctx = _Ctx(spec, me, agent, man, mode, cbf, inbox, robot, pub, stop)
    st = _State(np.zeros(F, np.float32))
    code = 0
    with open(log_path, "a", buffering=1) as log:
        try:
            # announce until the first tick (once every other agent's link is up)
            t_ready = time.monotonic()
            tk = None
            while not stop.is_set() and tk is None:
                if len(list(session.info.peers_zid())) >= spec.n_agents:
                    ready.put(b"1")
                tk = robot.wait_tick(0.1, stop)
                if time.monotonic() - t_ready > spec.startup_timeout_s:
                    raise TimeoutError("no tick from the simulator")
            last_tick_at = time.monotonic()
            cpu0 = time.process_time()
            while not stop.is_set():
                if tk is None:
                    if time.monotonic() - last_tick_at > spec.idle_timeout_s:
                        break
                    tk = robot.wait_tick(0.2, stop)
                    continue
                last_tick_at = time.monotonic()
                t_obs = time.time()
                if tk.episode != st.episode:  # a new episode: x(0) = 0, forget the old messages
                    st.episode, st.heard, st.where, st.first = tk.episode, {}, {}, tk.tick
                    st.beacon = None
                    st.x = np.zeros(F, np.float32)
                    if ctx.auc is not None:
                        ctx.auc.reset()
                    inbox.reset(tk.episode)
                if not tk.active:  # landed: sends nothing, commands nothing; alive: may rejoin
                    ready.put(b"1")
                    st.x = np.zeros(F, np.float32)
                    if ctx.auc is not None:  # it rejoins as a fresh bidder
                        ctx.auc.reset()
                    tk = robot.wait_tick(spec.idle_timeout_s, stop)
                    continue
                rec = _act(ctx, st, tk, t_obs, cpu0)
                cpu0 = time.process_time()
                log.write(json.dumps(rec) + "\n")
                tk = robot.wait_tick(spec.idle_timeout_s, stop)
        except Exception as e:  # reported through the exit code and the log
            log.write(json.dumps({"error": repr(e)}) + "\n")
            code = 1
        finally:
            for s in subs:
                s.undeclare()
            robot.close()
            session.close()
    return code


@dataclass
class _State:
    """What an agent carries from tick to tick."""

    x: np.ndarray
    """Its state x_i (``[F]``)."""
    episode: int = -1
    heard: dict = field(default_factory=dict)
    """sender -> the tick of its newest message."""
    where: dict = field(default_factory=dict)
    """sender -> the position in its newest message."""
    first: int = 0
    """The episode's first tick as seen by this agent."""
    beacon: object = None
    """The newest consumer beacon of the episode (``MsgSample`` of sender ``BEACON``)."""
    counted: tuple[int, int] = (0, 0)
    """The inbox's (lost, received) counts at the previous record."""


class _Ctx:
    """What an agent's tick works with (fixed for the run)."""

    def __init__(self, spec: AgentSpec, me: int, agent, m: dict, mode, cbf, inbox, robot, pub,
                 stop):  # fmt: skip
        self.spec, self.me, self.agent, self.mode, self.cbf = spec, me, agent, mode, cbf
        self.inbox, self.robot, self.pub, self.stop = inbox, robot, pub, stop
        self.n, self.F, self.U = m["dim"], m["state_dim"], m["unfolds"]
        self.vmax = float(m["v_max"])
        self.K = m["n_kinds"]
        self.bcs = list(m.get("broadcasts", []))
        """The consumers' broadcasts the step graph reads (the beacon's fields)."""
        self.auc = None
        """The auction ('auction' method; ``lgtc.deploy.auction_agent``)."""
        if spec.method == "auction":
            from lgtc.control.auction import AuctionConfig
            from lgtc.deploy.auction_agent import AuctionAgent

            self.auc = AuctionAgent(me, m["n_consumers"], self.K, AuctionConfig(**spec.auction),
                                    mode, self.vmax)  # fmt: skip
        self.beacon = bool(self.bcs) or self.auc is not None
        """Whether the agent reads the consumers' beacon (the auction: the initial demand)."""
        self.others = set(range(spec.n_agents)) - {me}


def _act(ctx: _Ctx, st: _State, tk, t_obs: float, cpu0: float) -> dict:
    """One active tick (module docstring): the ``U`` rounds of messages and steps, the CBF
    filter, the set-point; returns the tick's log record."""
    from lgtc.deploy.local_cbf import filter_command
    from lgtc.deploy.transport import BEACON, pack_msg

    n, F, U = ctx.n, ctx.F, ctx.U
    pos, sup = ctx.robot.read_pose(), ctx.robot.read_supply()
    vel = ctx.robot.read_velocity() if ctx.spec.lag_tau > 0 else np.zeros(n)
    lost0, received0 = st.counted  # since the previous record: every message is counted once
    ages: list[int] = []
    missing_ids: list[int] = []
    act = np.zeros(n, np.float32)
    compute = 0.0
    used: list = []
    for rnd in range(U):
        c0 = time.perf_counter()
        if ctx.auc is None:
            m = ctx.agent.message(pos, sup, ctx.mode, st.x if F else None)
        else:
            m = ctx.auc.message(pos)
        compute += time.perf_counter() - c0
        ctx.pub.put(pack_msg(st.episode, tk.tick, rnd, ctx.me, time.time(), m, vel))
        expected = _expected(
            ctx.others, st.heard, st.where, st.first, tk.tick, pos, ctx.spec, ctx.vmax
        )
        if ctx.beacon and rnd == 0:  # the consumers' beacon of this tick
            expected.add(BEACON)
        ex = ctx.spec.exchange_ms if ctx.spec.exchange_guard_ms is None else ctx.spec.exchange_guard_ms  # fmt: skip
        deadline = tk.t_start + ex / 1e3 * (rnd + 1) / U
        latest, fresh = ctx.inbox.gather(st.episode, tk.tick, rnd, expected, deadline, ctx.stop)
        b = latest.pop(BEACON, None)
        fresh.discard(BEACON)
        expected.discard(BEACON)  # its age is logged apart (beacon_age)
        if b is not None and b.episode == st.episode:
            st.beacon = b
        for s, mm in latest.items():
            if mm.episode == st.episode and mm.tick >= st.heard.get(s, -1):
                st.heard[s], st.where[s] = mm.tick, mm.data[:n].astype(np.float64)
        used, ages = _neighbours(latest, st.episode, tk.tick, rnd, pos, n,
                                 ctx.spec.comm_radius, ctx.spec.max_stale_ticks)  # fmt: skip
        missing_ids = sorted(expected - fresh)
        c0 = time.perf_counter()
        D = len(m)
        nm = np.stack([u.data for u in used]) if used else np.zeros((0, D), np.float32)
        nw = np.full(len(used), 1.0 / max(1, len(used)), np.float32)
        bc = _broadcasts(ctx, st, tk, pos, sup, nm[:, :n]) if ctx.beacon else None
        if ctx.auc is not None:
            inbox = [ctx.auc.decode(w.sender, w.data, n) for w in used]
            act, _ = ctx.auc.command(pos, sup, tk.consumer_pos, tk.consumer_radius,
                                       tk.consumer_demand, bc["consumer_demand0"], inbox)  # fmt: skip
            compute += time.perf_counter() - c0
            continue
        act, xn = ctx.agent.step(pos, sup, tk.consumer_pos, tk.consumer_demand,
                                 tk.consumer_radius, ctx.mode, nm, nw, st.x if F else None, bc)  # fmt: skip
        if F:
            st.x = xn
        compute += time.perf_counter() - c0
    c0 = time.perf_counter()
    u = act.astype(np.float64)
    silent = _silent(ctx, st, tk, latest, used)
    obst = used + silent
    margin = _margins(ctx, ages, [tk.tick - w.tick for w in silent])
    o_pos = np.stack([w.data[:n] for w in obst]).astype(np.float64) if obst else np.zeros((0, n))
    if ctx.cbf is not None and ctx.spec.lag_tau > 0:  # the stopping points
        nv = np.stack([w.vel for w in obst]) if obst else np.zeros((0, n))
        tau = ctx.spec.lag_tau  # z = p + tau v (lgtc.control.cbf.stopping_point)
        u = filter_command(ctx.cbf, pos + tau * vel, u, o_pos + tau * nv, margin)
    elif ctx.cbf is not None:
        u = filter_command(ctx.cbf, pos, u, o_pos, margin)
    compute += time.perf_counter() - c0
    ctx.robot.send_velocity(u)
    t_cmd = time.time()
    st.counted = (ctx.inbox.lost, ctx.inbox.received)
    rec = {
        "ep": st.episode, "tick": tk.tick,
        "obs_ms": round(1e3 * (t_obs - tk.t_start), 3),
        "cmd_ms": round(1e3 * (t_cmd - tk.t_start), 3),
        "compute_ms": round(1e3 * compute, 3), "nbrs": len(ages),
        "nbr_ids": [w.sender for w in used], "silent_ids": [w.sender for w in silent],
        "ages": ages, "missing": len(missing_ids), "missing_ids": missing_ids, "lost": ctx.inbox.lost - lost0,
        "received": ctx.inbox.received - received0,  # (lost ones included)
        "cbf_dev": round(float(np.abs(u - act).max()), 6),
        "beacon_age": _beacon_age(ctx, st, tk),
        **({} if ctx.auc is None else {"won": ctx.auc.core.consumer}),
        "u": np.round(u, 6).tolist(),
        "cpu_ms": round(1e3 * (time.process_time() - cpu0), 3),
    }  # fmt: skip
    return rec


def _margins(ctx: _Ctx, ages: list[int], silent_ages: list[int]) -> np.ndarray:
    """``[J]`` how much the filter widens the safety distance to each obstacle [choice]: 0 for
    this tick's message (exact: the batched filter); for a message ``a >= 1`` ticks old, what
    the sender may have moved since, ``v_max dt min(a, max_stale_ticks + 1)`` (plus ``tau
    v_max`` for the stopping points): the used stale ones and the silent ones (capped: a
    silent robot that missed its set-points has stopped; one alive but unheard is beyond
    what the filter can know)."""
    cap = ctx.spec.max_stale_ticks + 1
    a = np.asarray([*ages, *silent_ages], np.float64)
    m = ctx.vmax * (ctx.spec.dt * np.minimum(a, cap) + ctx.spec.lag_tau)
    return np.where(a > 0, m, 0.0)


def _silent(ctx: _Ctx, st: _State, tk, latest: dict, used: list) -> list:
    """The last messages of the senders out of ``S`` for silence (older than
    ``max_stale_ticks``, at most ``silent_ticks`` old) that the filter still avoids."""
    ids = {w.sender for w in used}
    out = []
    for s in sorted(latest):
        m = latest[s]
        age = tk.tick - m.tick
        if s not in ids and m.episode == st.episode and ctx.spec.max_stale_ticks < age <= ctx.spec.silent_ticks:  # fmt: skip
            out.append(m)
    return out


def _beacon_age(ctx: _Ctx, st: _State, tk) -> int | None:
    """The age in ticks of the beacon used (None: no beacon read, or none of this episode)."""
    if not ctx.beacon or st.beacon is None:
        return None
    return tk.tick - st.beacon.tick


def _broadcasts(ctx: _Ctx, st: _State, tk, pos, sup, nbr_pos) -> dict[str, np.ndarray]:
    """The consumers' broadcasts for the step graph [choice]: the newest beacon of the
    episode, whatever its age (the consumers move not; their counts change slowly); before
    the first one, the agent's own estimate: the presence counted over itself and the
    neighbours whose messages it used (positions, the env's ``at_consumer`` rule), its own
    persistent supply as the supply present, the outstanding demand as the initial one."""
    from lgtc.deploy.transport import beacon_fields

    M = len(tk.consumer_radius)
    if st.beacon is not None:
        return beacon_fields(st.beacon.data, M, ctx.K)
    team = np.concatenate([pos[None], np.asarray(nbr_pos, np.float64)])  # [1 + J, n]
    at = at_consumer_np(team, tk.consumer_pos, tk.consumer_radius)  # [1 + J, M] bool
    supply = np.zeros((M, ctx.K), np.float32)
    supply[at[0]] = (np.asarray(sup) * (ctx.mode == 1)).astype(np.float32)
    return {
        "consumer_demand0": np.asarray(tk.consumer_demand, np.float32),
        "consumer_supply": supply,
        "consumer_present": at.sum(0).astype(np.float32),
    }


def at_consumer_np(pos: np.ndarray, cpos: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """``lgtc.env.delivery.at_consumer`` in NumPy for ``pos [P, n]``: ``[P, M]`` bool, the
    consumer each is at (inside ``R_m``; where areas overlap, the nearest)."""
    d = np.linalg.norm(np.asarray(pos)[:, None] - np.asarray(cpos)[None], axis=-1)  # [P, M]
    inside = d <= np.asarray(radius)[None]
    nearest = np.where(inside, d, np.inf).argmin(-1)  # [P]
    return (np.arange(d.shape[1])[None] == nearest[:, None]) & inside


def _warm_up(agent, cbf, n: int, K: int, F: int, mode: np.ndarray) -> None:
    """First calls of the graphs and the filter (allocations, kernel choice) before the run."""
    z = np.zeros(n, np.float32)
    for J in (0, 1, 3):
        if agent is None:  # the auction: the filter only
            if cbf is not None:
                from lgtc.deploy.local_cbf import filter_command

                filter_command(cbf, z.astype(np.float64), np.ones(n) * 0.5, 0.05 * np.ones((J, n)))  # fmt: skip
            continue
        m = agent.message(z, np.ones(K), mode, np.zeros(F) if F else None)
        nm = np.tile(m, (J, 1))
        bc = {"consumer_demand0": np.ones((2, K)), "consumer_supply": np.zeros((2, K)),
              "consumer_present": np.zeros(2)}  # fmt: skip
        agent.step(z, np.ones(K), np.ones((2, n)), np.ones((2, K)), np.full(2, 0.1), mode, nm,
                   np.full(J, 1.0 / max(J, 1)), np.zeros(F) if F else None, bc)  # fmt: skip
        if cbf is not None:
            from lgtc.deploy.local_cbf import filter_command

            filter_command(cbf, z.astype(np.float64), np.ones(n) * 0.5, 0.05 * np.ones((J, n)))


def _die_with_parent() -> None:
    """Linux: get SIGKILL when the supervisor dies (no orphans even if it is killed)."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _preload() -> None:
    """Import what ``run_agent`` imports (onnxruntime, Zenoh, NumPy: no torch); a spare process
    does it before the run, so that its start at a ``rejoin`` fault does not take that time
    from the running agents, which share the CPU here (robots have a computer each)."""
    import onnxruntime  # noqa: F401
    import zenoh  # noqa: F401

    import lgtc.deploy.auction_agent
    import lgtc.deploy.local_cbf
    import lgtc.deploy.onnx_agent
    import lgtc.deploy.robot  # noqa: F401


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    standby = "--standby" in args
    args = [a for a in args if a != "--standby"]
    if len(args) != 2:
        raise SystemExit("usage: python -m lgtc.deploy.agent AGENT_JSON AGENT_INDEX [--standby]")
    _die_with_parent()
    spec = AgentSpec.load(args[0])
    if standby:
        _preload()
        if sys.stdin.readline().strip() != "go":  # the supervisor closed the pipe: not needed
            os._exit(0)
    code = run_agent(spec, int(args[1]))
    # the log is closed and the session too: skip the interpreter's finalization, where the
    # native libraries' teardown (Zenoh's runtime) can block for seconds on a loaded machine
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    main()
