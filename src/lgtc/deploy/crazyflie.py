"""A Crazyflie back end of the robot interface (cflib; the ``crazyflie`` extra).

``CrazyflieRobot`` maps the runtime's commands in arena units onto a Crazyflie's world-frame
velocity set-points and its state estimate back to arena units (``ArenaFrame``: the arena
``[-1, 1]^2`` is a box of ``2 * metres_per_unit`` metres centred at ``origin``):

- ``send_velocity(u)``: ``commander.send_velocity_world_setpoint(vx, vy, vz, 0)`` with
  ``(vx, vy) = metres_per_unit * u`` (radially clipped to ``v_max_mps``) and ``vz`` an
  altitude hold ``k_z (altitude - z)`` clipped to ``vz_max`` (the policy is planar); yaw rate 0;
- ``read_pose()``: the latest ``stateEstimate.x/y`` (a ``LogConfig`` at ``log_period_ms``) in
  arena units;
- ``read_supply()``: the supply the task assigned (``set_supply``; for the battery kind the
  caller may feed the battery level).

The caller connects (``cflib.crtp.init_drivers()``, ``SyncCrazyflie(uri)``), takes off and
hands the ``Crazyflie`` object over; ``close`` sends ``notify_setpoint_stop`` so the
high-level commander can land it. Tested without a radio: the packets cflib's ``Commander``
builds are captured and decoded (tests/deploy/test_crazyflie.py).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from lgtc.deploy.robot import Robot
from lgtc.validation import is_number, requirer

_require = requirer("ArenaFrame")


@dataclass(frozen=True)
class ArenaFrame:
    """Arena units <-> the flight space's metres, and the velocity limits on the vehicle."""

    origin: tuple[float, float] = (0.0, 0.0)
    """World position (m) of the arena's centre."""
    metres_per_unit: float = 1.0
    """Scale: one arena unit in metres."""
    v_max_mps: float = 1.0
    """Largest horizontal speed sent to the vehicle (m/s)."""
    altitude: float = 1.0
    """Flight altitude held by the vertical set-point (m)."""
    k_z: float = 1.5
    """Altitude-hold gain of the vertical velocity set-point (1/s)."""
    vz_max: float = 0.3
    """Largest vertical speed of the altitude hold (m/s)."""

    def __post_init__(self) -> None:
        _require(
            isinstance(self.origin, tuple) and len(self.origin) == 2
            and all(is_number(v) for v in self.origin),
            "origin", "a tuple of 2 finite numbers", self.origin,
        )  # fmt: skip
        for name in ("metres_per_unit", "v_max_mps", "altitude", "k_z", "vz_max"):
            v = getattr(self, name)
            _require(is_number(v) and v > 0, name, "a finite number > 0", v)

    def to_arena(self, xy_m: np.ndarray) -> np.ndarray:
        return (np.asarray(xy_m, dtype=float) - np.array(self.origin)) / self.metres_per_unit

    def to_world_velocity(self, u: np.ndarray) -> np.ndarray:
        v = np.asarray(u, dtype=float) * self.metres_per_unit
        speed = float(np.linalg.norm(v))
        return v * min(1.0, self.v_max_mps / speed) if speed > 0 else v


class CrazyflieRobot(Robot):
    """``Robot`` on a connected ``cflib.crazyflie.Crazyflie`` (see the module docstring).

    Args:
        cf: the connected Crazyflie (cflib).
        frame: the arena's placement and the vehicle's limits.
        n_kinds: K.
        log_period_ms: period of the state-estimate log.
        start_log: register and start the log (needs the connected link's TOC); False: the
            caller feeds ``on_log`` itself (e.g. from a motion-capture stream).
    """

    def __init__(self, cf, frame: ArenaFrame | None = None, n_kinds: int = 4,
                 log_period_ms: int = 20, start_log: bool = True) -> None:  # fmt: skip
        self.cf, self.frame = cf, frame if frame is not None else ArenaFrame()
        self._lock = threading.Lock()
        self._xyz = np.array([*self.frame.origin, self.frame.altitude], dtype=float)
        self._supply = np.zeros(n_kinds)
        self._log = None
        if start_log:
            self._start_log(log_period_ms)

    def _start_log(self, period_ms: int) -> None:
        from cflib.crazyflie.log import LogConfig

        cf = self.cf
        lc = LogConfig(name="lgtc_pose", period_in_ms=period_ms)
        for v in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z"):
            lc.add_variable(v, "float")
        cf.log.add_config(lc)
        lc.data_received_cb.add_callback(self.on_log)
        lc.start()
        self._log = lc

    def on_log(self, timestamp, data: dict, logconf=None) -> None:
        """The state-estimate log callback (cflib's ``data_received_cb``)."""
        with self._lock:
            self._xyz = np.array(
                [data["stateEstimate.x"], data["stateEstimate.y"], data["stateEstimate.z"]]
            )

    def set_supply(self, supply: np.ndarray) -> None:
        """The supply the task assigns this vehicle (payload, or the battery level)."""
        with self._lock:
            self._supply = np.array(supply, dtype=float)

    def read_pose(self) -> np.ndarray:
        with self._lock:
            return self.frame.to_arena(self._xyz[:2])

    def read_supply(self) -> np.ndarray:
        with self._lock:
            return self._supply.copy()

    def send_velocity(self, u: np.ndarray) -> None:
        f = self.frame
        vx, vy = f.to_world_velocity(np.asarray(u, dtype=float)[:2])
        with self._lock:
            z = float(self._xyz[2])
        vz = float(np.clip(f.k_z * (f.altitude - z), -f.vz_max, f.vz_max))
        self.cf.commander.send_velocity_world_setpoint(float(vx), float(vy), vz, 0.0)

    def close(self) -> None:
        if self._log is not None:
            self._log.stop()
        self.cf.commander.send_notify_setpoint_stop()
