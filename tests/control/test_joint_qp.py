"""``JointQP``: an environment's commands do not depend on the batch it is solved in, and
the direct daqp call gives ``qpsolvers``' solution bit for bit (the expert's labels in
training)."""

from __future__ import annotations

import numpy as np
import qpsolvers

from lgtc.control import Expert
from lgtc.control.joint_qp import JointQP
from lgtc.env import EnvConfig


def _qp() -> JointQP:
    return Expert(EnvConfig()).qp


def _crowded(seed: int, B: int = 40, N: int = 10):
    """Scenes with close pairs (agents within a 0.5 box, some at the arena's wall), random
    commands up to v_max, some agents disabled."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.25, 0.25, (B, N, 2)) + rng.uniform(-0.75, 0.75, (B, 1, 2))
    pos[::7, 0] = [0.999, 0.0]  # at the wall: the wall bounds bind
    u = rng.normal(size=(B, N, 2))
    u *= 0.5 / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 0.5)
    active = rng.uniform(size=(B, N)) > 0.15
    pos[3] = 0.0  # every pair far inside d_s: the slack fallback
    return pos, u, active


def test_each_environment_gets_the_same_commands_alone_and_in_a_batch():
    qp = _qp()
    for seed in range(3):
        pos, u, active = _crowded(seed)
        want = np.stack([qp.solve(pos[b], u[b], active[b]) for b in range(len(pos))])
        got = qp.solve_batch(pos, u, active)
        assert got.tobytes() == want.tobytes()
        assert not np.array_equal(got, np.where(active[..., None], u, 0.0))  # QPs were solved
    assert qp.n_slack > 0  # the fallback was exercised too
    spread = np.zeros((2, 3, 2))  # no close pair: the references come back
    spread[:, :, 0] = [0.0, 0.5, -0.5]
    ref = np.full((2, 3, 2), 0.1)
    assert np.array_equal(qp.solve_batch(spread, ref, np.ones((2, 3), bool)), ref)


def test_direct_daqp_is_qpsolvers_daqp_bit_for_bit(monkeypatch):
    qp = _qp()
    seen = []
    real = qp._solve

    def both(P, q, G, h, lb, ub):
        x = real(P, q, G, h, lb, ub)
        y = qpsolvers.solve_qp(P, q, G, h, lb=lb, ub=ub, solver="daqp")
        seen.append((x is None and y is None) or (x.tobytes() == y.tobytes()))
        return x

    monkeypatch.setattr(qp, "_solve", both)
    pos, u, active = _crowded(7)
    qp.solve_batch(pos, u, active)
    assert len(seen) > 10 and all(seen)
