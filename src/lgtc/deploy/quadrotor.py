"""Rigid-body quadrotors of Crazyflie size in MuJoCo, tracking velocity set-points
(``lgtc deploy sim --dynamics quadrotor``; docs/deploy.md §4).

The policy is trained on single integrators (``p' = u``). Here each agent is a free rigid
body (mass 27 g, diagonal inertia ``(1.66, 1.66, 2.93) 1e-5 kg m^2``, four rotors at the
corners of a 92 mm motor-to-motor X, i.e. 32.5 mm along each body axis), with:

- **rotors**: MuJoCo actuators on four sites, thrust along the body z axis and a reaction
  torque ``+-kappa f`` (``kappa = 0.006 m``) about it; each thrust follows its command through
  a first-order lag (``motor_tau = 20 ms``, MuJoCo's ``filter`` dynamics) and is limited to
  ``[0, 0.15 N]`` (thrust-to-weight about 2.3);
- **a cascaded controller at the physics rate (500 Hz)**: a velocity loop
  ``a = k_v (v_ref - v)`` in the horizontal plane (tilt-limited to ``max_tilt_deg``) and an
  altitude hold ``a_z = k_z (z_0 - z) - d_z v_z``; the desired thrust vector
  ``m (a + g e_3)`` gives the collective thrust (its projection on the body z axis) and the
  desired attitude (yaw 0); a geometric attitude controller on SO(3),
  ``tau = -K_R e_R - K_w e_w + w x J w`` with ``K_R = J w_n^2``, ``K_w = 2 zeta J w_n``;
  then the X mixer (least squares within the thrust limits, clipped).

Units are the arena's with 1 unit = 1 m (the paper's hardware arena is a few metres across,
``v_max = 1 m/s``). Collisions between bodies are off: the simulator measures the distances.
``QuadrotorTeam.advance(u, dt)`` integrates ``dt`` of physics with the set-points ``u [N, 2]``
held and returns the horizontal positions ``[N, 2]``: the lag and overshoot that the
single-integrator policy did not see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lgtc.validation import is_number, requirer

_require = requirer("QuadrotorConfig")


@dataclass(frozen=True)
class QuadrotorConfig:
    """A Crazyflie-size quadrotor and its velocity-tracking controller."""

    mass: float = 0.027
    """kg."""
    inertia: tuple[float, float, float] = (1.66e-5, 1.66e-5, 2.93e-5)
    """Diagonal inertia, kg m^2."""
    motor_to_motor: float = 0.092
    """Diagonal distance between two opposite motors, m."""
    max_thrust: float = 0.15
    """Per rotor, N."""
    torque_ratio: float = 0.006
    """kappa: reaction torque per unit thrust, m."""
    motor_tau: float = 0.02
    """First-order lag of a rotor's thrust, s."""
    altitude: float = 1.0
    """z_0, flight altitude, m."""
    timestep: float = 0.002
    """Physics and control period, s (500 Hz)."""
    k_v: float = 5.0
    """Velocity loop gain, 1/s."""
    max_tilt_deg: float = 30.0
    """Largest tilt the velocity loop asks for."""
    k_z: float = 25.0
    """Altitude gain, 1/s^2."""
    d_z: float = 10.0
    """Altitude damping, 1/s."""
    att_freq: float = 25.0
    """w_n of the attitude loop, rad/s."""
    att_damping: float = 0.8
    """zeta of the attitude loop."""

    def __post_init__(self) -> None:
        for name in ("mass", "motor_to_motor", "max_thrust", "torque_ratio", "motor_tau",
                     "timestep", "k_v", "k_z", "d_z", "att_freq", "att_damping", "altitude"):  # fmt: skip
            v = getattr(self, name)
            _require(is_number(v) and v > 0, name, "a finite number > 0", v)
        _require(
            isinstance(self.inertia, tuple) and len(self.inertia) == 3
            and all(is_number(v) and v > 0 for v in self.inertia),
            "inertia", "a tuple of 3 numbers > 0", self.inertia,
        )  # fmt: skip
        _require(
            is_number(self.max_tilt_deg) and 0 < self.max_tilt_deg < 80,
            "max_tilt_deg", "a number in (0, 80)", self.max_tilt_deg,
        )  # fmt: skip
        _require(
            4 * self.max_thrust > 9.81 * self.mass,
            "max_thrust", f"more than a quarter of the weight ({9.81 * self.mass / 4:.3g} N)",
            self.max_thrust,
        )  # fmt: skip

    @property
    def velocity_lag(self) -> float:
        """tau = 1 / k_v: the velocity loop as a first-order lag ``v' = (v_ref - v) / tau``
        (what the stopping-point CBF models, docs/deploy.md §4), s."""
        return 1.0 / self.k_v

    @property
    def arm(self) -> float:
        """Motor offset along each body axis (X layout), m."""
        return self.motor_to_motor / 2 / np.sqrt(2)


def team_xml(pos: np.ndarray, cfg: QuadrotorConfig) -> str:
    """The MJCF of ``N`` quadrotors starting at ``pos [N, 2]`` (at altitude, level, at rest)."""
    a, k = cfg.arm, cfg.torque_ratio
    ix, iy, iz = cfg.inertia
    bodies, acts = [], []
    # X layout: (x, y, spin sign): front-right, back-right, back-left, front-left
    motors = ((a, -a, -1), (-a, -a, 1), (-a, a, -1), (a, a, 1))
    for i, (x, y) in enumerate(np.asarray(pos, dtype=float)):
        sites = "".join(
            f'<site name="m{i}_{j}" pos="{mx} {my} 0" size="0.01"/>'
            for j, (mx, my, _) in enumerate(motors)
        )
        bodies.append(
            f'<body name="cf{i}" pos="{x} {y} {cfg.altitude}"><freejoint/>'
            f'<inertial pos="0 0 0" mass="{cfg.mass}" diaginertia="{ix} {iy} {iz}"/>'
            f'<geom type="box" size="{a} {a} 0.008" contype="0" conaffinity="0" density="0"/>'
            f"{sites}</body>"
        )
        for j, (_, _, s) in enumerate(motors):
            acts.append(
                f'<general site="m{i}_{j}" gear="0 0 1 0 0 {s * k}" dyntype="filter" '
                f'dynprm="{cfg.motor_tau}" gainprm="1" ctrllimited="true" '
                f'ctrlrange="0 {cfg.max_thrust}"/>'
            )
    return (
        f'<mujoco model="crazyflies"><option timestep="{cfg.timestep}" gravity="0 0 -9.81"/>'
        f"<worldbody>{''.join(bodies)}</worldbody><actuator>{''.join(acts)}</actuator></mujoco>"
    )


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    """``[N, 4]`` (w, x, y, z) unit quaternions -> ``[N, 3, 3]`` rotation matrices."""
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


class QuadrotorTeam:
    """``N`` quadrotors in one MuJoCo model, each tracking its velocity set-point.

    Args:
        pos: ``[N, 2]`` initial horizontal positions (m).
        cfg: the vehicle and its controller.
    """

    def __init__(self, pos: np.ndarray, cfg: QuadrotorConfig | None = None) -> None:
        import mujoco

        self.cfg = cfg if cfg is not None else QuadrotorConfig()
        self.N = len(pos)
        self.model = mujoco.MjModel.from_xml_string(team_xml(pos, self.cfg))
        self.data = mujoco.MjData(self.model)
        self._mj = mujoco
        c = self.cfg
        hover = c.mass * 9.81 / 4
        self.data.act[:] = hover  # start at hover thrust, at rest
        self.data.ctrl[:] = hover
        mujoco.mj_forward(self.model, self.data)
        a, k = c.arm, c.torque_ratio
        motors = ((a, -a, -1), (-a, -a, 1), (-a, a, -1), (a, a, 1))
        # [T, tau_x, tau_y, tau_z] = A f
        A = np.array([[1.0] * 4, [m[1] for m in motors], [-m[0] for m in motors],
                      [m[2] * k for m in motors]])  # fmt: skip
        self._mix = np.linalg.inv(A)
        J = np.array(c.inertia)
        self._J = J
        self._KR = J * c.att_freq**2
        self._Kw = J * 2 * c.att_damping * c.att_freq
        self._amax = 9.81 * np.tan(np.radians(c.max_tilt_deg))

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(pos [N, 3], vel [N, 3] world, rotation [N, 3, 3], body rates [N, 3])``."""
        q = self.data.qpos.reshape(self.N, 7)
        v = self.data.qvel.reshape(self.N, 6)
        return q[:, :3].copy(), v[:, :3].copy(), _quat_to_mat(q[:, 3:]), v[:, 3:].copy()

    def positions(self) -> np.ndarray:
        """``[N, 2]`` horizontal positions."""
        return self.data.qpos.reshape(self.N, 7)[:, :2].copy()

    def control(self, v_ref: np.ndarray) -> np.ndarray:
        """Rotor thrust commands ``[N, 4]`` for horizontal velocity set-points ``[N, 2]``."""
        c = self.cfg
        p, v, R, w = self.state()
        a = np.zeros((self.N, 3))
        a[:, :2] = c.k_v * (v_ref - v[:, :2])
        n = np.linalg.norm(a[:, :2], axis=-1, keepdims=True)
        a[:, :2] *= np.minimum(1.0, self._amax / np.maximum(n, 1e-12))
        a[:, 2] = c.k_z * (c.altitude - p[:, 2]) - c.d_z * v[:, 2]
        Fd = c.mass * (a + np.array([0.0, 0.0, 9.81]))
        T = np.einsum("ni,ni->n", Fd, R[:, :, 2])  # collective thrust along the body z axis
        b3 = Fd / np.linalg.norm(Fd, axis=-1, keepdims=True)
        b2 = np.cross(b3, np.array([1.0, 0.0, 0.0]))
        b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
        b1 = np.cross(b2, b3)
        Rd = np.stack([b1, b2, b3], axis=-1)  # columns
        E = np.einsum("nji,njk->nik", Rd, R) - np.einsum("nji,njk->nik", R, Rd)
        eR = 0.5 * np.stack([E[:, 2, 1], E[:, 0, 2], E[:, 1, 0]], -1)
        tau = -self._KR * eR - self._Kw * w + np.cross(w, self._J * w)
        f = np.concatenate([T[:, None], tau], -1) @ self._mix.T  # [N, 4]
        return np.clip(f, 0.0, c.max_thrust)

    def advance(self, v_ref: np.ndarray, duration: float) -> np.ndarray:
        """Fly ``duration`` seconds with the set-points ``v_ref [N, 2]`` held; the horizontal
        positions ``[N, 2]`` after it."""
        v_ref = np.asarray(v_ref, dtype=float).reshape(self.N, 2)
        for _ in range(max(1, round(duration / self.cfg.timestep))):
            self.data.ctrl[:] = self.control(v_ref).reshape(-1)
            self._mj.mj_step(self.model, self.data)
        return self.positions()
