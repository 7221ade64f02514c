"""Transport, inbox rule and the robot interface of the runtime, in one process."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

pytest.importorskip("zenoh")

from lgtc.deploy.agent import AgentSpec, Inbox, _expected, _neighbours
from lgtc.deploy.robot import Robot, SimRobot
from lgtc.deploy.transport import (
    endpoint,
    free_ports,
    key,
    pack_cmd,
    pack_msg,
    pack_obs,
    unpack_cmd,
    unpack_msg,
    unpack_obs,
    zenoh_config,
)


class _Sample:
    """What a Zenoh subscriber callback receives: a key and a payload."""

    def __init__(self, payload: bytes, key_expr: str = "lgtc/r/msg/1") -> None:
        self.key_expr = key_expr

        class P:
            def to_bytes(self_inner) -> bytes:
                return payload

        self.payload = P()


def test_payload_round_trips():
    o = unpack_obs(pack_obs(2, 17, 123.5, True, [0.1, -0.2], [0.5, 0, 0], [[1, 2], [3, 4]],
                            [[1, 0, 0], [0, 1, 0]], [0.15, 0.2]), 2, 3)  # fmt: skip
    assert (o.episode, o.tick, o.t_start, o.active) == (2, 17, 123.5, True)
    np.testing.assert_array_equal(o.consumer_pos, [[1, 2], [3, 4]])
    np.testing.assert_array_equal(o.consumer_radius, [0.15, 0.2])
    m = unpack_msg(pack_msg(0, 4, 1, 3, 9.0, np.arange(5, dtype=np.float32)))
    assert (m.tick, m.round, m.sender) == (4, 1, 3) and m.data.dtype == np.float64
    big = np.array([2**30 + 1, -1, 2**52], np.int64)  # an auction table's integers: exact
    np.testing.assert_array_equal(unpack_msg(pack_msg(0, 1, 0, 2, 0.0, big)).data, big)
    c = unpack_cmd(pack_cmd(1, 8, [0.3, -0.4]))
    assert c.tick == 8 and list(c.u) == [0.3, -0.4]


@pytest.mark.parametrize("ep", ["tcp/0.0.0.0:7447", "tcp/192.168.1.5:7447", "tcp/example.org:1"])
def test_non_loopback_endpoints_are_refused(ep):
    with pytest.raises(ValueError, match="loopback"):
        zenoh_config([ep], [])
    with pytest.raises(ValueError, match="loopback"):
        zenoh_config(["tcp/127.0.0.1:7000"], [ep])
    zenoh_config([ep], [], allow_lan=True)  # an explicit LAN deployment


def test_inbox_emulates_loss_at_the_given_rate_and_keeps_the_newest():
    box = Inbox(me=0, loss=0.25, latency_s=0.0, seed=1)
    for t in range(2000):
        box.on_sample(_Sample(pack_msg(0, t, 0, 1, 0.0, np.zeros(3, np.float32))))
    assert box.received == 2000 and 0.22 < box.lost / 2000 < 0.28
    assert box.latest[1].tick >= 1990
    box.on_sample(_Sample(pack_msg(0, 5, 0, 1, 0.0, np.zeros(3, np.float32))))  # late, old
    assert box.latest[1].tick >= 1990
    box.on_sample(_Sample(pack_msg(0, 9999, 0, 0, 0.0, np.zeros(3, np.float32))))  # own
    assert 0 not in box.latest


def test_inbox_latency_and_gather_deadline():
    box = Inbox(me=0, loss=0.0, latency_s=0.05, seed=0)
    stop = threading.Event()
    box.on_sample(_Sample(pack_msg(0, 3, 0, 2, 0.0, np.zeros(3, np.float32))))
    assert 2 not in box.latest  # not available before the latency has passed
    t0 = time.time()
    latest, fresh = box.gather(0, 3, 0, {2}, t0 + 1.0, stop)
    assert fresh == {2} and 0.03 < time.time() - t0 < 0.5
    t0 = time.time()
    latest, fresh = box.gather(0, 4, 0, {2}, t0 + 0.05, stop)  # agent 2's tick-4 message is lost
    assert fresh == set() and time.time() - t0 >= 0.045 and latest[2].tick == 3


def test_neighbour_rule_range_and_staleness():
    def m(sender, tick, pos, rnd=0):
        return unpack_msg(pack_msg(0, tick, rnd, sender, 0.0, np.r_[pos, 0.0].astype(np.float32)))

    latest = {1: m(1, 10, [0.5, 0]), 2: m(2, 8, [0.2, 0]), 3: m(3, 7, [0.1, 0]),
              4: m(4, 10, [1.5, 0]), 5: m(5, 10, [0.0, 0.3], rnd=1)}  # fmt: skip
    used, ages = _neighbours(latest, 0, 10, 0, np.zeros(2), 2, 1.0, max_stale=2)
    # 1 fresh; 2 stale by 2 ticks (kept); 3 too old (dropped); 4 out of range; 5 is another
    # round's message of this tick (kept, counted stale)
    assert [u.sender for u in used] == [1, 2, 5] and ages == [0, 2, 1]


def test_sim_robot_over_zenoh_on_loopback():
    """The simulator's side publishes an observation; the robot reads its pose and supply,
    and its set-point arrives tagged with that tick."""
    import zenoh

    p_sim, p_rob = free_ports(2)
    sim = zenoh.open(zenoh_config([endpoint(p_sim)], []))
    rob_s = zenoh.open(zenoh_config([endpoint(p_rob)], [endpoint(p_sim)]))
    got = []
    try:
        sub = sim.declare_subscriber(key("t", "cmd", 2), lambda s: got.append(unpack_cmd(s.payload.to_bytes())))  # fmt: skip
        robot = SimRobot(rob_s, "t", 2, 2, 3)
        assert isinstance(robot, Robot)
        pub = sim.declare_publisher(key("t", "obs", 2))
        tk = None
        for _ in range(50):  # until the link is up
            pub.put(pack_obs(0, 7, time.time(), True, [0.25, -0.5], [0, 0.7, 0], [[0, 0]], [[1, 0, 0]], [0.1]))  # fmt: skip
            tk = robot.wait_tick(0.1)
            if tk is not None:
                break
        assert tk is not None and tk.tick == 7 and tk.active
        np.testing.assert_allclose(robot.read_pose(), [0.25, -0.5])
        np.testing.assert_allclose(robot.read_supply(), [0, 0.7, 0])
        robot.send_velocity(np.array([0.1, 0.2]))
        for _ in range(100):
            if got:
                break
            time.sleep(0.01)
        assert got and got[0].tick == 7 and list(got[0].u) == [0.1, 0.2]
        assert robot.wait_tick(0.05) is None  # the same tick is not returned twice
        robot.close()
        sub.undeclare()
    finally:
        rob_s.close()
        sim.close()


def test_cbf_fast_path_equals_the_filter():
    """The agent's filter (its own row, NumPy) gives the batched filter's result for it."""
    import torch

    from lgtc.control.cbf import CBFConfig, CBFFilter
    from lgtc.deploy.local_cbf import filter_command

    f = CBFFilter(CBFConfig())
    mine = CBFConfig()
    rng = np.random.default_rng(0)
    for _ in range(300):
        pos = rng.uniform(-1, 1, 2)
        nb = pos + rng.normal(0, 0.4, (int(rng.integers(0, 4)), 2))
        u = rng.normal(0, 0.8, 2)
        L = 1 + len(nb)
        p = torch.from_numpy(np.concatenate([pos[None], nb])).unsqueeze(0)
        ur = torch.zeros(1, L, 2, dtype=torch.float64)
        ur[0, 0] = torch.from_numpy(u)
        g = torch.zeros(1, L, L, dtype=torch.float64)
        g[0, 0, 1:] = 1
        ref = f.filter(p, ur, g)[0, 0].numpy()
        np.testing.assert_allclose(filter_command(mine, pos, u, nb), ref, atol=1e-12)


def test_a_round_waits_only_for_possible_neighbours():
    spec = AgentSpec(run="r", n_agents=5, export_dir=".", listen=(), connect=(), dt=0.05,
                     comm_radius=1.0, max_stale_ticks=2)  # fmt: skip
    others, pos = {1, 2, 3, 4}, np.zeros(2)
    assert _expected(others, {}, {}, 10, 11, pos, spec, 1.0) == others  # episode start
    assert _expected(others, {}, {}, 10, 13, pos, spec, 1.0) == set()  # never heard: gone
    heard = {1: 20, 2: 20, 3: 17, 4: 20}
    where = {1: np.array([0.5, 0]), 2: np.array([1.05, 0]), 3: np.array([0.1, 0]),
             4: np.array([1.5, 0])}  # fmt: skip
    # 1 in range; 2 just outside C but may have come within it; 3 silent for 4 ticks (gone);
    # 4 too far to be a neighbour now
    assert _expected(others, heard, where, 0, 21, pos, spec, 1.0) == {1, 2}


def test_velocities_travel_with_observations_and_messages():
    o = unpack_obs(pack_obs(0, 1, 2.0, True, [0.1, -0.2], [0.5], [[1, 2]], [[1]], [0.15],
                            vel=[0.7, -0.3]), 2, 1)  # fmt: skip
    np.testing.assert_array_equal(o.vel, [0.7, -0.3])
    np.testing.assert_array_equal(o.consumer_radius, [0.15])
    m = unpack_msg(pack_msg(0, 4, 1, 3, 9.0, np.arange(5, dtype=np.float32), [0.25, -1.5]))
    np.testing.assert_array_equal(m.vel, [0.25, -1.5])
    np.testing.assert_array_equal(m.data, np.arange(5))
    assert unpack_msg(pack_msg(0, 4, 1, 3, 9.0, np.arange(5, dtype=np.float32))).vel.shape == (0,)


def test_inbox_bursty_loss_has_the_rate_and_the_mean_burst_length():
    """Gilbert-Elliott per sender: loss rate 0.3, mean burst 5 messages (runs of losses)."""
    box = Inbox(me=0, loss=0.3, latency_s=0.0, seed=3, burst=5.0)
    lost = []
    for t in range(20000):
        before = box.lost
        box.on_sample(_Sample(pack_msg(0, t, 0, 1, 0.0, np.zeros(3, np.float32))))
        lost.append(box.lost > before)
    runs, k = [], 0
    for x in [*lost, False]:
        if x:
            k += 1
        elif k:
            runs.append(k)
            k = 0
    assert 0.27 < np.mean(lost) < 0.33
    assert 4.5 < np.mean(runs) < 5.5  # independent loss at 0.3 would give 1 / 0.7 = 1.43
