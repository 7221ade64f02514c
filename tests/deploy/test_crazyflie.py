"""The Crazyflie back end's command mapping, without a radio: the packets of cflib's own
``Commander`` are captured at the link and decoded."""

from __future__ import annotations

import struct

import numpy as np
import pytest

pytest.importorskip("cflib")

from cflib.crazyflie.commander import Commander
from cflib.crtp.crtpstack import CRTPPort

from lgtc.deploy.crazyflie import ArenaFrame, CrazyflieRobot
from lgtc.deploy.robot import Robot


class PacketSink:
    """The radio link replaced by a list: what a Crazyflie object would send."""

    class _Platform:
        def get_protocol_version(self) -> int:
            return 10  # current firmware: TYPE_VELOCITY_WORLD, yaw rate not negated

    def __init__(self) -> None:
        self.packets = []
        self.platform = self._Platform()
        self.commander = Commander(self)

    def send_packet(self, pk, *args, **kwargs) -> None:
        self.packets.append(pk)


def _setpoint(pk):
    assert pk.port == CRTPPort.COMMANDER_GENERIC and pk.channel == 0
    kind, vx, vy, vz, yaw = struct.unpack("<Bffff", bytes(pk.data))
    return kind, vx, vy, vz, yaw


def test_velocity_setpoint_mapping():
    sink = PacketSink()
    frame = ArenaFrame(origin=(1.0, -0.5), metres_per_unit=1.5, v_max_mps=1.2, altitude=0.8)
    robot = CrazyflieRobot(sink, frame, n_kinds=4, start_log=False)
    assert isinstance(robot, Robot)
    robot.on_log(0, {"stateEstimate.x": 1.0, "stateEstimate.y": -0.5, "stateEstimate.z": 0.8})
    robot.send_velocity(np.array([0.4, -0.2]))
    kind, vx, vy, vz, yaw = _setpoint(sink.packets[-1])
    assert kind == 8  # TYPE_VELOCITY_WORLD
    assert (vx, vy) == pytest.approx((0.6, -0.3))  # arena units/s -> m/s
    assert vz == pytest.approx(0.0, abs=1e-7) and yaw == 0.0  # at altitude, no yaw
    # too fast after scaling: clipped to the vehicle's limit, direction kept
    robot.send_velocity(np.array([1.0, 0.0]))
    _, vx, vy, _, _ = _setpoint(sink.packets[-1])
    assert (vx, vy) == pytest.approx((1.2, 0.0))
    # below the altitude: climb, bounded
    robot.on_log(0, {"stateEstimate.x": 1.0, "stateEstimate.y": -0.5, "stateEstimate.z": 0.2})
    robot.send_velocity(np.zeros(2))
    _, _, _, vz, _ = _setpoint(sink.packets[-1])
    assert vz == pytest.approx(0.3)


def test_pose_and_supply_in_arena_units():
    sink = PacketSink()
    robot = CrazyflieRobot(sink, ArenaFrame(origin=(2.0, 1.0), metres_per_unit=2.0), 3, start_log=False)  # fmt: skip
    robot.on_log(0, {"stateEstimate.x": 3.0, "stateEstimate.y": 0.0, "stateEstimate.z": 1.0})
    np.testing.assert_allclose(robot.read_pose(), [0.5, -0.5])
    robot.set_supply([0, 0.6, 0])
    np.testing.assert_allclose(robot.read_supply(), [0, 0.6, 0])
    robot.close()
    assert len(sink.packets) == 1 and sink.packets[0].port == CRTPPort.COMMANDER_GENERIC


def test_bad_frame_is_refused():
    with pytest.raises(ValueError, match="metres_per_unit"):
        ArenaFrame(metres_per_unit=0)
