"""MuJoCo quadrotors of Crazyflie size tracking velocity set-points (``--dynamics quadrotor``)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from lgtc.deploy.quadrotor import QuadrotorConfig, QuadrotorTeam, team_xml


def test_vehicle_is_crazyflie_size():
    import mujoco

    cfg = QuadrotorConfig()
    m = mujoco.MjModel.from_xml_string(team_xml(np.zeros((1, 2)), cfg))
    assert m.body_mass[1] == pytest.approx(0.027)
    sites = m.site_pos[:4]
    diag = np.linalg.norm(sites[0, :2] - sites[2, :2])
    assert diag == pytest.approx(0.092)  # motor to motor
    assert m.nu == 4 and 4 * cfg.max_thrust > 2 * 9.81 * cfg.mass  # thrust-to-weight > 2


def test_hover_holds_position_and_altitude():
    q = QuadrotorTeam(np.array([[0.2, -0.3], [-0.5, 0.5]]))
    p = q.advance(np.zeros((2, 2)), 2.0)
    np.testing.assert_allclose(p, [[0.2, -0.3], [-0.5, 0.5]], atol=1e-3)
    np.testing.assert_allclose(q.state()[0][:, 2], 1.0, atol=5e-3)


def test_velocity_step_is_tracked_with_lag():
    """Unlike the single integrator (velocity at once), the body takes time to tilt and
    accelerate: a lag of the order of 1 / k_v, then the set-point is tracked."""
    q = QuadrotorTeam(np.zeros((1, 2)))
    v = []
    for _ in range(30):  # 1.5 s at 20 Hz
        q.advance(np.array([[0.8, -0.4]]), 0.05)
        v.append(q.state()[1][0, :2].copy())
    v = np.array(v)
    assert np.linalg.norm(v[0]) < 0.5 * np.linalg.norm([0.8, -0.4])  # after 50 ms: lagging
    np.testing.assert_allclose(v[-1], [0.8, -0.4], atol=0.02)  # tracked
    assert abs(q.state()[0][0, 2] - 1.0) < 0.03  # altitude held while tilting
    # the distance flown falls short of the integrator's 1.5 s * |u|
    assert np.linalg.norm(q.positions()[0]) < 1.5 * np.linalg.norm([0.8, -0.4])


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="max_thrust"):
        QuadrotorConfig(max_thrust=0.05)
    with pytest.raises(ValueError, match="max_tilt_deg"):
        QuadrotorConfig(max_tilt_deg=90)


def _head_on(tau: float, margin: float, offset: float) -> float:
    """Two quadrotors 1.2 m apart commanded at v_max straight at each other, each filtering
    its own command with the agent's local CBF (its stopping point and the other's when
    ``tau > 0``); the smallest distance between the bodies over 3 s at the physics rate."""
    from lgtc.control.cbf import CBFConfig, stopping_point
    from lgtc.deploy.local_cbf import filter_command

    cbf = CBFConfig(safe_distance=CBFConfig().safe_distance + margin)
    q = QuadrotorTeam(np.array([[-0.6, offset], [0.6, -offset]]))
    u_ref = np.array([[1.0, 0.0], [-1.0, 0.0]])
    dmin = np.inf
    for _ in range(60):
        z = stopping_point(q.positions(), q.state()[1][:, :2], tau)
        u = np.stack([filter_command(cbf, z[i], u_ref[i], z[[1 - i]]) for i in range(2)])
        for _k in range(25):  # one 50 ms tick at the 500 Hz physics rate
            p = q.advance(u, 0.002)
            dmin = min(dmin, float(np.linalg.norm(p[0] - p[1])))
    return dmin


@pytest.mark.parametrize("offset", [0.0, 0.02])
def test_head_on_quadrotors_keep_the_safety_distance(offset):
    """The stopping-point filter with the runtime's margin keeps the bodies >= d_s = 0.11 m
    apart head-on (and slightly off-axis); they do close in to about d_s + margin. The
    single-integrator filter on the positions lets the lagging bodies nearly touch."""
    from lgtc.control.cbf import CBFConfig
    from lgtc.deploy.config import DeployConfig

    d_s, margin = CBFConfig().safe_distance, DeployConfig("x").cbf_lag_margin
    tau = QuadrotorConfig().velocity_lag
    got = _head_on(tau, margin, offset)
    assert d_s <= got
    if offset == 0.0:
        assert got < d_s + margin + 0.005
        assert _head_on(0.0, margin, offset) < 0.5 * d_s
