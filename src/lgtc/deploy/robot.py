"""The robot interface of the runtime, and its simulator implementation (docs/deploy.md).

An agent process talks to its body through one small class, ``Robot``: send a velocity
set-point, read the pose, read the supply. Everything else the agent needs per tick (the
tick clock, the consumers' observation, whether it is still flying) comes from a
``TaskFeed``. ``SimRobot`` is both, over Zenoh, for the simulator process
(``lgtc.deploy.runtime``); a Crazyflie (cflib, ``lgtc.deploy.crazyflie``) or ROS 2 back end
implements ``Robot`` in one file: ``send_velocity`` -> the firmware's world-frame velocity set-point, ``read_pose`` -> the
state estimate (Lighthouse / motion capture), ``read_supply`` -> the payload or battery the
task assigns; its ``TaskFeed`` is a local 20 Hz clock plus the task server's consumer topic.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from lgtc.deploy.transport import ObsSample, key, pack_cmd, unpack_obs


class Robot(ABC):
    """One robot as the runtime sees it. Units: the arena's (1 unit = 1 m on the hardware),
    seconds; ``n``-dimensional world frame (the policy's ``n = 2`` is the horizontal plane;
    a flying robot holds its altitude itself)."""

    @abstractmethod
    def send_velocity(self, u: np.ndarray) -> None:
        """Command the velocity set-point ``u [n]`` (``|u| <= v_max``), held until the next."""

    @abstractmethod
    def read_pose(self) -> np.ndarray:
        """The latest position estimate ``[n]``."""

    @abstractmethod
    def read_supply(self) -> np.ndarray:
        """The latest supply per resource kind ``[K]`` (battery, payload)."""

    def read_velocity(self) -> np.ndarray:
        """The latest velocity estimate ``[n]`` (the stopping-point CBF filter needs it,
        docs/deploy.md §4; a back end without one cannot run that filter)."""
        raise NotImplementedError(f"{type(self).__name__} has no velocity estimate")

    def close(self) -> None:  # noqa: B027 (optional hook)
        """Release the link (default: nothing to release)."""


@dataclass(frozen=True)
class Tick:
    """What a ``TaskFeed`` gives an agent at a tick."""

    episode: int
    tick: int
    t_start: float
    """Wall-clock start of the tick (``time.time()``); the set-point is due by ``t_start + dt``."""
    active: bool
    """False once the robot has landed / was disabled: it then sends nothing."""
    consumer_pos: np.ndarray
    consumer_demand: np.ndarray
    consumer_radius: np.ndarray


class SimRobot(Robot):
    """A simulated robot: its observations arrive from the simulator process on
    ``lgtc/<run>/obs/<i>``; its set-points go to ``lgtc/<run>/cmd/<i>`` tagged with the tick of
    the last observation read. Also the agent's ``TaskFeed`` (``wait_tick``).

    Args:
        session: an open ``zenoh.Session``.
        run: the run id of the keys.
        agent: this robot's index i.
        dim, n_kinds: n and K of the payloads.
    """

    def __init__(self, session, run: str, agent: int, dim: int, n_kinds: int) -> None:
        import zenoh

        self.agent, self.n, self.K = agent, dim, n_kinds
        self._cond = threading.Condition()
        self._latest: ObsSample | None = None
        self._used: tuple[int, int] = (-1, -1)
        self._pub = session.declare_publisher(
            key(run, "cmd", agent), express=True, priority=zenoh.Priority.REAL_TIME
        )
        self._sub = session.declare_subscriber(key(run, "obs", agent), self._on_obs)

    def _on_obs(self, sample) -> None:
        o = unpack_obs(sample.payload.to_bytes(), self.n, self.K)
        with self._cond:
            if self._latest is None or (o.episode, o.tick) > (
                self._latest.episode,
                self._latest.tick,
            ):
                self._latest = o
            self._cond.notify_all()

    # ----- TaskFeed ---------------------------------------------------------------------------
    def wait_tick(self, timeout: float, stop: threading.Event | None = None) -> Tick | None:
        """The newest tick not yet returned (older ones are skipped: a late agent catches up),
        or None after ``timeout`` seconds or once ``stop`` is set."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                o = self._latest
                if o is not None and (o.episode, o.tick) > self._used:
                    self._used = (o.episode, o.tick)
                    self._obs = o
                    return Tick(o.episode, o.tick, o.t_start, o.active, o.consumer_pos,
                                o.consumer_demand, o.consumer_radius)  # fmt: skip
                left = end - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                self._cond.wait(min(left, 0.05))

    def wake(self) -> None:
        """Wake a ``wait_tick`` (e.g. on stop)."""
        with self._cond:
            self._cond.notify_all()

    # ----- Robot ------------------------------------------------------------------------------
    def read_pose(self) -> np.ndarray:
        return np.array(self._obs.pos, dtype=np.float64)

    def read_supply(self) -> np.ndarray:
        return np.array(self._obs.supply, dtype=np.float64)

    def read_velocity(self) -> np.ndarray:
        return np.array(self._obs.vel, dtype=np.float64)

    def send_velocity(self, u: np.ndarray) -> None:
        o = self._obs
        self._pub.put(pack_cmd(o.episode, o.tick, np.asarray(u, dtype=np.float64)))

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()
