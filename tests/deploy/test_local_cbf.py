"""The agent process's NumPy CBF filter (``lgtc.deploy.local_cbf``) gives the batched torch
``CBFFilter``'s commands, and the agent process imports no torch."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from lgtc.control.cbf import CBFConfig, CBFFilter
from lgtc.deploy.local_cbf import filter_command, project, rows

TOL = 1e-9  # float64 both; the two enumerate the same candidates in the same order


def _instances(seed: int, n: int, count: int):
    """Random crowded teams: agents in a small box (many neighbour rows, near walls), commands
    up to 1.5 v_max (the ball active), some pairs already inside d_s (the fallback)."""
    g = torch.Generator().manual_seed(seed)
    for _ in range(count):
        N = int(torch.randint(2, 9, (1,), generator=g))
        half = float(torch.empty(1).uniform_(0.15, 1.0, generator=g))
        pos = (torch.rand(1, N, n, generator=g, dtype=torch.float64) * 2 - 1) * half
        if n == 2:
            pos = pos + torch.tensor([0.95 - half, 0.0], dtype=torch.float64)  # a wall near
        u = (torch.rand(1, N, n, generator=g, dtype=torch.float64) * 2 - 1) * 1.5
        yield pos, u


@pytest.mark.parametrize("n", [2, 3])
def test_numpy_filter_equals_the_torch_filter(n):
    cfg = CBFConfig()
    torch_cbf = CBFFilter(cfg)  # the NumPy filter reads the same config
    changed = worst = 0.0
    for pos, u in _instances(n, n, 150):
        N = pos.shape[1]
        graph = torch.ones(1, N, N, dtype=torch.float64)  # everyone hears everyone (C = 1)
        ref = torch_cbf.filter(pos, u, graph)[0].numpy()
        p, uu = pos[0].numpy(), u[0].numpy()
        for i in range(N):
            others = np.delete(p, i, axis=0)
            got = filter_command(cfg, p[i], uu[i], others)
            worst = max(worst, float(np.abs(got - ref[i]).max()))
            changed += float(np.abs(ref[i] - uu[i]).max() > 1e-6)
    assert worst <= TOL, worst
    assert changed > 100  # the instances exercise the filter, not only its identity


def test_the_agent_process_imports_no_torch():
    """What ``python -m lgtc.deploy.agent`` imports (``_preload``: the graphs' runtime, the
    filter, the auction, the transport) needs none of the core install's heavy dependencies:
    the ``robot`` extra (onnxruntime, numpy, eclipse-zenoh) is enough."""
    heavy = ("torch", "scipy", "numba", "tyro", "matplotlib", "qpsolvers", "tensorboard")
    code = (
        "import sys, lgtc.deploy.agent as a; a._preload(); "
        "import lgtc.deploy.transport, lgtc.deploy.faults; "
        f"print([m for m in {heavy!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_margins_give_way_where_they_leave_no_command():
    """A stale neighbour behind (x = -0.2, widened by 0.15 to 0.26: the agent must move away
    from it at u_x >= 0.345) and a fresh one ahead (x = +0.115: u_x <= 0.0245) leave no
    feasible command; the filter then keeps the unwidened rows, the fresh neighbour's first,
    instead of the least-violation candidate of the widened problem."""
    cfg = CBFConfig(arena=None)
    pos, u_ref = np.zeros(2), np.array([1.0, 0.0])
    nbr = np.array([[-0.2, 0.0], [0.115, 0.0]])
    margin = np.array([0.15, 0.0])
    a, b = rows(cfg, pos, nbr, margin)
    assert not project(u_ref, a, b, cfg.v_max, cfg.tol)[1]  # the widened problem is infeasible
    got = filter_command(cfg, pos, u_ref, nbr, margin)
    a0, b0 = rows(cfg, pos, nbr)
    assert (a0 @ got >= b0 - 1e-9).all()  # every real row holds
    np.testing.assert_allclose(got, filter_command(cfg, pos, u_ref, nbr), atol=1e-12)
    fresh = 2 * (pos - nbr[1])
    assert fresh @ got >= -(cfg.gamma / 2) * (0.115**2 - cfg.safe_distance**2) - 1e-12
    # a feasible widened problem keeps its margins
    far = np.array([[-0.4, 0.0], [0.115, 0.0]])
    np.testing.assert_allclose(
        filter_command(cfg, pos, u_ref, far, margin),
        project(u_ref, *rows(cfg, pos, far, margin), cfg.v_max, cfg.tol)[0],
        atol=1e-12,
    )
