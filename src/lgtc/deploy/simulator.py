"""The simulator of ``lgtc deploy sim``: the environment with ``B = 1`` stepping at ``1 / dt``
wall-clock, publishing each agent's observation and applying its velocity set-point
(docs/deploy.md §2).

Tick ``t``: at ``T_t = T_0 + t dt`` the observers' ``tick_start`` runs (the fault injector
acts on the processes there), landed agents that announced themselves again are re-enabled,
every agent's observation is published; the simulator then waits for the active agents'
set-points of tick ``t`` until ``T_t + dt`` (the deadline) and steps the environment as soon
as all are in (or at the deadline). A set-point that misses the deadline is a *deadline
miss*; the robot then holds its last set-point (as a Crazyflie's commander does). An agent
with no set-point on time for ``setpoint_timeout_s`` is landed (``ResourceEnv.disable``).
After the step every observer's ``stepped`` gets the tick's ``TickRecord`` (metrics, the
JSONL log, the animation, the fault injector's coverage of a lost agent's consumer).

The clock (``DeployConfig.clock``). 'wall': as above, every time is the wall clock's. 'tick'
[choice]: the simulator's time is the tick's, ``t dt``: the set-point timeout and the rejoin
hold-off are counted in ticks, a set-point is waited for as long as the agent's process runs
(not killed, not stopped; up to ``tick_guard_s``), and a restarted process is waited for
until it has announced itself. Nothing measured in ticks then depends on how fast the
machine is (the tests run so); a tick takes as long as its slowest agent (no pacing: ticks
follow each other as soon as every running agent has answered).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch


class Commands:
    """The set-points and announcements received by the simulator (Zenoh callbacks)."""

    def __init__(self, n: int, dim: int) -> None:
        self.cond = threading.Condition()
        self.latest: dict[int, tuple[int, int, np.ndarray, float]] = {}
        self.ready: set[int] = set()
        self.announced: dict[int, float] = {}
        """Agent -> when it last announced itself (``ready``), for the rejoin rule."""
        self.heard: dict[int, float] = {}
        """Agent -> when its last set-point or announcement arrived."""
        self.n, self.dim = n, dim

    def on_cmd(self, sample) -> None:
        from lgtc.deploy.transport import index_of, unpack_cmd

        i = index_of(sample.key_expr)
        c = unpack_cmd(sample.payload.to_bytes())
        with self.cond:
            prev = self.latest.get(i)
            if prev is None or (c.episode, c.tick) >= (prev[0], prev[1]):
                self.latest[i] = (c.episode, c.tick, c.u[: self.dim], time.time())
            self.heard[i] = time.time()
            self.cond.notify_all()

    def on_ready(self, sample) -> None:
        from lgtc.deploy.transport import index_of

        with self.cond:
            i = index_of(sample.key_expr)
            self.ready.add(i)
            self.announced[i] = self.heard[i] = time.time()
            self.cond.notify_all()

    def wait(self, episode: int, tick: int, agents: list[int], deadline: float,
             patient=None, guard: float | None = None) -> dict[int, float]:  # fmt: skip
        """Wait until each of ``agents`` has a set-point of (episode, tick) or ``deadline``;
        ``{agent: arrival time}`` of those that made it. ``patient()`` (the 'tick' clock):
        the agents waited for beyond the deadline, up to the wall time ``guard``, re-evaluated
        as they wait (a process killed meanwhile is not waited for)."""
        with self.cond:
            while True:
                got = {i: v[3] for i, v in self.latest.items() if (v[0], v[1]) == (episode, tick)}
                now = time.time()
                if set(agents) <= set(got):
                    break
                if now >= deadline and (
                    patient is None or now >= guard or patient() & set(agents) <= set(got)
                ):
                    break
                self.cond.wait(max(1e-4, min(max(deadline - now, 0.005), 0.05)))
            return got if patient is not None else {i: t for i, t in got.items() if t <= deadline}

    def wait_announced(self, agent: int, since: float, guard: float, any_sample: bool = False) -> bool:  # fmt: skip
        """Wait until ``agent`` announced itself (``any_sample``: or sent a set-point) after the
        wall time ``since``, or until the wall time ``guard``."""
        seen = self.heard if any_sample else self.announced
        with self.cond:
            while seen.get(agent, -1.0) <= since:
                left = guard - time.time()
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.05))
            return True


def sleep_until(t: float) -> None:
    while True:
        left = t - time.time()
        if left <= 0:
            return
        time.sleep(min(left, 0.002) if left < 0.004 else left - 0.002)


@dataclass
class TickRecord:
    """What happened in one tick, as the observers see it after the step."""

    ep: int
    tick: int
    T: float
    """Scheduled start (wall clock)."""
    late: float
    """How late the tick started (s)."""
    arrivals: dict[int, float]
    missed: list[int]
    faulted: set[int]
    """Agents inside a fault window (their misses are the fault's, not the runtime's)."""
    landed: list[int]
    """Agents landed by the set-point timeout in this tick."""
    rejoined: list[int]
    """Landed agents let back in at the start of this tick."""
    pos: np.ndarray
    active: np.ndarray
    reward: np.ndarray
    info: dict


class Observer:
    """Notified by the simulator; every hook is optional."""

    def episode_start(self, sim: Simulator, ep: int) -> None: ...

    def tick_start(self, sim: Simulator, tick: int) -> None: ...

    def stepped(self, sim: Simulator, rec: TickRecord) -> None: ...

    def episode_end(self, sim: Simulator, ep: int) -> None: ...


@dataclass
class Robots:
    """The simulated robots of an episode: the env, and the quadrotors if they fly."""

    env: object
    dyn: object | None
    last_u: np.ndarray
    last_ok: np.ndarray
    landed: dict[int, tuple[float, float]] = field(default_factory=dict)
    """Agents the runtime disabled by the set-point timeout (they may rejoin) -> when (the
    simulator's clock, the wall clock)."""


class Simulator:
    """The tick loop (see the module docstring) over ``cfg.episodes`` episodes."""

    def __init__(self, cfg, env_cfg, scene, session, run: str, cmds: Commands,
                 observers: list[Observer], dynamics_factory=None, faulted=None,
                 running=None) -> None:  # fmt: skip
        self.cfg, self.env_cfg, self.scene = cfg, env_cfg, scene
        self.session, self.run, self.cmds = session, run, cmds
        self.observers, self.dynamics_factory = observers, dynamics_factory
        self.faulted = faulted if faulted is not None else (lambda: set())
        self.running = running if running is not None else (lambda: set(range(self.N)))
        """The agents whose process runs (the 'tick' clock waits for their set-points)."""
        self.tick_clock = cfg.clock == "tick"
        self.N, self.n, self.dt = env_cfg.n_agents, env_cfg.dim, env_cfg.dt
        # the simulated robots: the env steps with its single integrator, or the quadrotors fly
        self.sim_cfg = env_cfg if cfg.dynamics == "integrator" else replace(env_cfg, strict_actions=False, v_max=4 * env_cfg.v_max)  # fmt: skip
        self.robots: Robots | None = None
        self.ep = 0
        import zenoh

        from lgtc.deploy.transport import key

        prio = zenoh.Priority.REAL_TIME
        self.pubs = [session.declare_publisher(key(run, "obs", i), express=True, priority=prio) for i in range(self.N)]  # fmt: skip
        # the consumers' beacon, for a task that observes their coverage or presence
        self.beacon = None
        if env_cfg.observe_coverage or env_cfg.observe_presence or cfg.method == "auction":
            self.beacon = session.declare_publisher(key(run, "beacon"), express=True, priority=prio)  # fmt: skip

    def _notify(self, hook: str, *args) -> None:
        for o in self.observers:
            getattr(o, hook)(self, *args)

    def run_episodes(self) -> None:
        """Every episode, back to back (episode k: seed + k); then the publishers go."""
        try:
            for ep in range(self.cfg.episodes):
                self.episode(ep)
                time.sleep(0.2)
        finally:
            for p in self.pubs:
                p.undeclare()
            if self.beacon is not None:
                self.beacon.undeclare()

    def episode(self, ep: int) -> None:
        from lgtc.env import ResourceEnv

        seed = self.cfg.seed + ep
        env = ResourceEnv(self.sim_cfg, batch_size=1, seed=seed)
        if self.scene is not None:
            self.scene(env, seed)
        dyn = None if self.dynamics_factory is None else self.dynamics_factory(env.pos[0].numpy())
        self.ep, self._u_env = ep, None
        grace = (0.0 if self.tick_clock else time.time()) + 1.0  # before the first set-point
        self.robots = Robots(env, dyn, np.zeros((self.N, self.n)), np.full(self.N, grace))
        self._notify("episode_start", ep)
        t0 = time.time() + 0.3
        for t in range(self.env_cfg.max_steps):
            self.tick(t, t0 + t * self.dt)
        self._notify("episode_end", ep)

    def clock(self, t: int) -> float:
        """The simulator's time at tick ``t``: the wall clock's, or ``t dt`` (the 'tick' clock)."""
        return t * self.dt if self.tick_clock else time.time()

    def tick(self, t: int, T: float) -> None:
        from lgtc.deploy.transport import pack_obs

        rb, ep, N = self.robots, self.ep, self.N
        env = rb.env
        if not self.tick_clock:  # the 'tick' clock runs as fast as the agents answer
            sleep_until(T)
        self._notify("tick_start", t)
        rejoined = self._rejoin(t)
        late = time.time() - T
        if self.tick_clock:  # the tick starts now: its deadlines count from here
            T = time.time()
        o = env.observe()
        cp, cd, cr = (o.consumer_pos[0].numpy(), o.consumer_demand[0].numpy(), o.consumer_radius[0].numpy())  # fmt: skip
        act = env.active[0].numpy().copy()
        vel = self.velocities()
        if self.beacon is not None:
            self.beacon.put(beacon_payload(o, ep, t, T, env.demand0))
        for i in range(N):
            self.pubs[i].put(pack_obs(ep, t, T, act[i], o.agent_pos[0, i].numpy(), o.agent_supply[0, i].numpy(), cp, cd, cr, vel[i]))  # fmt: skip
        want = [i for i in range(N) if act[i]]
        if self.tick_clock:
            guard = time.time() + self.cfg.tick_guard_s
            got = self.cmds.wait(ep, t, want, T + self.dt, self.running, guard)
        else:
            got = self.cmds.wait(ep, t, want, T + self.dt)
        now = self.clock(t)
        u, miss = self._setpoints(want, got, now)
        faulted = self.faulted()
        landed = []
        for i in miss:
            if now - rb.last_ok[i] > self.cfg.setpoint_timeout_s:
                env.disable(i)
                rb.landed[i] = (now, time.time())
                landed.append(i)
        if rb.dyn is not None:
            new_pos = rb.dyn.advance(u, self.dt)
            u_env = (torch.from_numpy(new_pos).to(env.pos.dtype) - env.pos[0]) / self.dt
            u_env = u_env * env.active[0].unsqueeze(-1)
        else:
            u_env = torch.from_numpy(u).to(env.pos.dtype)
        self._u_env = u_env
        _, reward, _, _, info = env.step(u_env.unsqueeze(0))
        rec = TickRecord(ep, t, T, late, got, miss, set(faulted), landed, rejoined,
                         env.pos[0].numpy(), env.active[0].numpy(), reward[0].double().numpy(),
                         info)  # fmt: skip
        self._notify("stepped", rec)

    def velocities(self) -> np.ndarray:
        """``[N, n]`` the robots' velocities now: the quadrotors' (their state estimate), or
        the single integrators' last step."""
        rb = self.robots
        if rb.dyn is not None:
            return rb.dyn.state()[1][:, : self.n]
        u = getattr(self, "_u_env", None)
        return np.zeros((self.N, self.n)) if u is None else u.double().numpy()

    def _setpoints(self, want: list[int], got: dict[int, float], now: float) -> tuple[np.ndarray, list[int]]:  # fmt: skip
        """This tick's set-points (a late agent's last one held, or 0 with ``on_miss='stop'``)
        and the agents that missed; ``now``: the simulator's clock (``clock``)."""
        rb = self.robots
        u = np.zeros((self.N, self.n))
        miss = []
        with self.cmds.cond:
            for i in want:
                if i in got:
                    rb.last_u[i] = self.cmds.latest[i][2]
                    rb.last_ok[i] = now if self.tick_clock else got[i]
                else:
                    miss.append(i)
                    if self.cfg.on_miss == "stop":
                        rb.last_u[i] = 0.0
                u[i] = rb.last_u[i]
        return u, miss

    def _rejoin(self, t: int) -> list[int]:
        """Re-enable landed agents that announced themselves after they were landed, once
        ``rejoin_after_s`` has passed since."""
        rb = self.robots
        now = self.clock(t)
        back = []
        for i in sorted(rb.landed):
            at = self.cmds.announced.get(i)
            when, wall = rb.landed[i]
            if at is not None and at > wall and now - when >= self.cfg.rejoin_after_s - 1e-9:
                enable(rb.env, i)
                del rb.landed[i]
                rb.last_ok[i] = now
                rb.last_u[i] = 0.0
                back.append(i)
        return back


def beacon_payload(o, ep: int, t: int, T: float, demand0) -> bytes:
    """The consumers' beacon of environment 0 of observation ``o`` (``pack_beacon``); the
    initial demand is ``demand0 [B, M, K]`` where the task does not observe it (the auction's
    allocated demand on persistent kinds: a consumer's demand is broadcast at the start)."""
    from lgtc.deploy.transport import pack_beacon

    M, K = o.consumer_demand.shape[1:]
    zero = np.zeros((M, K))

    def get(v, empty):
        return empty if v is None else v[0].double().numpy()

    return pack_beacon(ep, t, T, get(o.consumer_demand0, get(demand0, zero)), get(o.consumer_supply, zero),
                       get(o.consumer_present, np.zeros(M)))  # fmt: skip


def enable(env, agent: int) -> None:
    """Put a landed ``agent`` back into the game (the inverse of ``ResourceEnv.disable``)."""
    env.enable(agent)


def wait_until_up(cmds: Commands, N: int, procs, timeout_s: float, out: Path) -> None:
    """Block until every agent announced itself (or raise: a process died, or the timeout)."""
    t_wait = time.monotonic() + timeout_s
    with cmds.cond:
        while len(cmds.ready) < N:
            dead = procs.dead()
            if dead:
                raise RuntimeError(f"agent process(es) {dead} exited during start-up (see {out / 'agents'})")  # fmt: skip
            if time.monotonic() > t_wait:
                raise TimeoutError(f"only agents {sorted(cmds.ready)} of {N} came up in {timeout_s} s")  # fmt: skip
            cmds.cond.wait(0.1)
