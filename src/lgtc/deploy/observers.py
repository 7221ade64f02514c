"""What watches the simulator's ticks (``lgtc.deploy.simulator.Observer``): the metrics of an
episode, the JSONL log, the animation's snapshots, and the fault injector."""

from __future__ import annotations

import json
import signal
from dataclasses import dataclass, field

import numpy as np

from lgtc.deploy.faults import Kill, ProcessFault, Rejoin, Stall
from lgtc.deploy.simulator import Observer, Simulator, TickRecord


@dataclass
class EpisodeLog:
    """What the simulator measured in one episode."""

    seed: int
    demand_satisfied: float = 0.0
    return_per_agent: float = 0.0
    collisions: int = 0
    min_pairwise_distance: float = float("inf")
    deadline_misses: int = 0
    """Agent-ticks whose set-point was not in by the deadline, outside the fault windows."""
    miss_ticks: int = 0
    """Ticks in which some agent outside a fault window missed the deadline."""
    fault_misses: int = 0
    """Misses of agents inside a fault window (killed, stalled, restarting)."""
    disabled_by_timeout: tuple = ()
    rejoined: tuple = ()
    """``(agent, tick)`` of landed agents let back in."""
    publish_late_ms_max: float = 0.0
    """Largest lateness of the simulator's own observation publication."""
    faults: list = field(default_factory=list)
    """One record per process fault: agent, kind, tick, consumer, reallocation, back_tick."""
    kill: dict | None = None
    """The first kill's record (None without one)."""


class Metrics(Observer):
    """Per-episode metrics (``EpisodeLog``); ``logs`` holds the finished episodes."""

    def __init__(self) -> None:
        self.logs: list[EpisodeLog] = []

    def episode_start(self, sim: Simulator, ep: int) -> None:
        self.lg = EpisodeLog(seed=sim.cfg.seed + ep)
        self.ret = np.zeros(sim.N)

    def stepped(self, sim: Simulator, rec: TickRecord) -> None:
        lg = self.lg
        lg.publish_late_ms_max = max(lg.publish_late_ms_max, 1e3 * rec.late)
        real = [i for i in rec.missed if i not in rec.faulted]
        lg.deadline_misses += len(real)
        lg.miss_ticks += bool(real)
        lg.fault_misses += len(rec.missed) - len(real)
        lg.disabled_by_timeout += tuple(rec.landed)
        lg.rejoined += tuple((i, rec.tick) for i in rec.rejoined)
        self.ret += rec.reward
        lg.collisions += int(rec.info["collisions"][0])
        pa, a_ = rec.pos, rec.active
        if a_.sum() >= 2:
            d = np.linalg.norm(pa[:, None] - pa[None], axis=-1)
            d[~(a_[:, None] & a_[None])] = np.inf
            np.fill_diagonal(d, np.inf)
            lg.min_pairwise_distance = min(lg.min_pairwise_distance, float(d.min()))

    def episode_end(self, sim: Simulator, ep: int) -> None:
        self.lg.demand_satisfied = float(sim.robots.env.demand_satisfied()[0])
        self.lg.return_per_agent = float(self.ret.mean())
        self.logs.append(self.lg)


class SimLog(Observer):
    """``OUT/sim.jsonl``: one line per tick (arrival times, misses, positions, demand)."""

    def __init__(self, f) -> None:
        self.f = f

    def stepped(self, sim: Simulator, rec: TickRecord) -> None:
        self.f.write(json.dumps({
            "ep": rec.ep, "tick": rec.tick, "late_ms": round(1e3 * rec.late, 3),
            "arrival_ms": {str(i): round(1e3 * (v - rec.T), 3) for i, v in rec.arrivals.items()},
            "missed": rec.missed, "active": int(rec.active.sum()),
            "faulted": sorted(rec.faulted),
            "pos": np.round(rec.pos, 7).tolist(),
            "demand_satisfied": round(float(rec.info["demand_satisfied"][0]), 6),
        }) + "\n")  # fmt: skip


class Animation(Observer):
    """Snapshots of the first episode for ``OUT/episode.gif`` (every other tick)."""

    def __init__(self) -> None:
        self.snaps: list = []

    def _snap(self, sim: Simulator) -> None:
        from lgtc.env.render import Snapshot

        self.snaps.append(Snapshot.from_env(sim.robots.env))

    def episode_start(self, sim: Simulator, ep: int) -> None:
        if ep == 0:
            self._snap(sim)

    def stepped(self, sim: Simulator, rec: TickRecord) -> None:
        if rec.ep == 0 and ((rec.tick + 1) % 2 == 0 or rec.tick + 1 == sim.env_cfg.max_steps):
            self._snap(sim)


def consumer_at(pos: np.ndarray, cpos: np.ndarray, radius: np.ndarray) -> int:
    """The nearest consumer whose area holds ``pos``, or -1."""
    d = np.linalg.norm(cpos - pos[None], axis=-1)
    inside = d <= radius
    return int(np.where(inside, d, np.inf).argmin()) if inside.any() else -1


_KIND = {Kill: "kill", Stall: "stall", Rejoin: "rejoin"}


class FaultInjector(Observer):
    """Acts the process faults on the agent processes at their times (episode 0), keeps the
    fault windows (from the fault until the agent's first set-point on time after its process
    is back; a kill's never ends) and each fault's reallocation time (seconds until the
    consumer the agent was in has another active agent inside, held 1 s)."""

    def __init__(self, faults: list[ProcessFault], procs) -> None:
        self.procs = procs
        self.todo = sorted(((t, a, f) for f in faults for t, a in f.actions()), key=lambda x: x[0])
        self.window: dict[int, bool] = {}  # agent -> its process is back (waiting for a set-point)
        self.records: list[dict] = []
        self.cover: list[list[bool]] = []

    def faulted(self) -> set[int]:
        return set(self.window)

    def running(self) -> set[int]:
        """The agents whose process runs now (not killed, not stopped)."""
        return {i for i, p in enumerate(self.procs.procs) if p.poll() is None} - self.procs.stopped

    def tick_start(self, sim: Simulator, tick: int) -> None:
        env = sim.robots.env
        while sim.ep == 0 and self.todo and tick * sim.dt >= self.todo[0][0]:
            _, action, f = self.todo.pop(0)
            i = f.agent
            if action in ("cont", "start"):  # the process is back (its fault began earlier)
                if action == "cont":
                    self._resume(sim, i)
                else:
                    self._restart(sim, i)
                self.window[i] = True
                continue
            if action == "kill":
                self.procs.kill(i)
            elif action == "stop":
                self.procs.signal(i, signal.SIGSTOP)
            else:
                self._restart(sim, i)
            self.window[i] = action == "restart"
            c = consumer_at(env.pos[0, i].numpy(), env.consumer_pos[0].numpy(), env.radius[0].numpy())  # fmt: skip
            self.records.append({"fault": _KIND[type(f)], "agent": i, "tick": tick, "time_s": tick * sim.dt, "consumer": c})  # fmt: skip
            self.cover.append([])

    def _resume(self, sim: Simulator, i: int) -> None:
        """SIGCONT agent ``i``; with the 'tick' clock the simulator waits until it is heard
        from again (a set-point of the tick it resumes on, or, landed, its announcement)."""
        import time

        t0 = time.time()
        self.procs.signal(i, signal.SIGCONT)
        if sim.tick_clock:
            sim.cmds.wait_announced(i, t0, time.time() + sim.cfg.tick_guard_s, any_sample=True)

    def _restart(self, sim: Simulator, i: int) -> None:
        """A fresh process for agent ``i``; with the 'tick' clock the simulator waits until it
        has announced itself (its start-up takes no ticks, however slow the machine)."""
        import time

        t0 = time.time()
        self.procs.restart(i)
        if sim.tick_clock:
            sim.cmds.wait_announced(i, t0, time.time() + sim.cfg.tick_guard_s)

    def stepped(self, sim: Simulator, rec: TickRecord) -> None:
        for i, back in list(self.window.items()):
            if back and i in rec.arrivals:
                del self.window[i]
                for r in self.records:
                    if r["agent"] == i and "back_tick" not in r and r["fault"] != "kill":
                        r["back_tick"] = rec.tick
        env = sim.robots.env
        cpos, rad = env.consumer_pos[0].numpy(), env.radius[0].numpy()
        for r, cov in zip(self.records, self.cover, strict=True):
            c = r["consumer"]
            if c >= 0:
                inside = np.linalg.norm(rec.pos - cpos[c], axis=-1) <= rad[c]
                ok = rec.active.copy()
                ok[r["agent"]] = False
                cov.append(bool((inside & ok).any()))

    def episode_end(self, sim: Simulator, ep: int) -> None:
        from lgtc.eval.metrics import reallocation_time

        if ep != 0:
            return
        hold = max(1, round(1.0 / sim.dt))
        for r, cov in zip(self.records, self.cover, strict=True):
            if r["consumer"] >= 0:
                k = r["tick"]
                r["reallocation_s"] = reallocation_time([False] * k + cov, k, sim.dt, hold)
