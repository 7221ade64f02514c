"""lgtc.assign: method "exact" against the SCIP reference (the MIQP of Eq. QP)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pyscipopt", reason="the SCIP reference needs the lgtc[scip] extra")

from assign_helpers import general_instance

from lgtc.assign import solve_assignment
from lgtc.assign.instances import random_instances
from lgtc.assign.problem import objective
from lgtc.assign.scip import solve_scip_one

RTOL, ATOL = 1e-7, 1e-9


def _instances(rng: np.random.Generator, count: int, sizes: list[tuple[int, int]]):
    """Cycle through reset-like instances (1 to 3 kinds per agent), general random ones, and
    reset-like ones with demands floored at 0.01 (as the environment passes them)."""
    for t in range(count):
        n, m = sizes[t % len(sizes)]
        if t % 3 == 1:
            so, de, dist, act = general_instance(rng, n, m, int(rng.integers(1, 5)))
        else:
            k = int(rng.integers(2, 7))
            ra = int(rng.integers(1, min(3, k) + 1))
            so, de, dist = (x[0] for x in random_instances(rng, 1, n, m, k, min(2, k), ra))
            act = np.ones(n, dtype=bool)
            if t % 4 == 0:
                act[rng.integers(n)] = False
            if t % 3 == 2:
                de = np.maximum(de, 0.01)
        yield so, de, dist, act


def _compare(instances) -> int:
    count = 0
    for so, de, dist, act in instances:
        t = [torch.from_numpy(x[None]) for x in (so, de, dist, act)]
        ex = solve_assignment(*t, method="exact")
        sc = solve_assignment(*t, method="scip")
        assert bool(ex.optimal[0]) and bool(sc.optimal[0])
        a = ex.assignment[0].numpy()
        assert (a[~act] == -1).all()
        if act.sum() >= de.shape[0]:
            assert set(a[act].tolist()) == set(range(de.shape[0]))
        e, s = float(ex.objective[0]), float(sc.objective[0])
        assert e == pytest.approx(s, rel=RTOL, abs=ATOL), (so, de, dist, act)
        count += 1
    return count


def test_exact_matches_scip_quick() -> None:
    rng = np.random.default_rng(100)
    assert _compare(_instances(rng, 150, [(3, 2), (4, 3), (5, 2), (6, 3), (7, 4), (8, 3)])) == 150


@pytest.mark.slow
@pytest.mark.parametrize("part", range(4))
def test_exact_matches_scip_many(part: int) -> None:
    """>= 1000 instances in all with the quick test: N in 3..8 here, plus N = 10..12; the
    same instances in four parts (every fourth one), which parallel workers share."""
    rng = np.random.default_rng(200)
    sizes = [(3, 3), (4, 2), (5, 3), (5, 4), (6, 2), (6, 4), (7, 3), (8, 2), (8, 4), (8, 5)]
    assert _compare(list(_instances(rng, 860, sizes))[part::4]) == 215
    big = [(10, 4), (11, 3), (12, 4), (12, 5)]
    assert _compare(list(_instances(np.random.default_rng(300), 36, big))[part::4]) == 9


def test_scip_formulations_agree() -> None:
    rng = np.random.default_rng(5)
    for so, de, dist, act in _instances(rng, 24, [(5, 2), (7, 3), (9, 4)]):
        a1, p1, _ = solve_scip_one(so, de, dist, act, None, "residual")
        a2, p2, _ = solve_scip_one(so, de, dist, act, None, "expand")
        assert p1 and p2
        o1, o2 = objective(so, de, dist, a1), objective(so, de, dist, a2)
        assert o1 == pytest.approx(o2, rel=RTOL, abs=ATOL)
    with pytest.raises(ValueError, match="formulation"):
        solve_scip_one(so, de, dist, act, None, "bad")


def test_scip_time_limit_flags_are_consistent() -> None:
    """SCIP stopped by a time limit: best solution so far, flag consistent with gap. The limit
    (1 ns) has passed before SCIP can prove anything, on any machine."""
    rng = np.random.default_rng(9)
    so, de, dist = random_instances(rng, 2, 30, 8, 4, 2, 2)
    t = [torch.from_numpy(x) for x in (so, de, dist)]
    quick = solve_assignment(*t, method="scip", time_limit=1e-9)
    assert ((quick.gap == 0) == quick.optimal).all()
    assert (~quick.optimal).any()
    a = quick.assignment.numpy()
    for b in range(2):
        assert set(a[b].tolist()) == set(range(8))
    best = solve_assignment(*t, method="exact")
    assert best.optimal.all()
    assert (quick.objective >= best.objective - 1e-9).all()
    assert (quick.objective - quick.gap <= best.objective + 1e-6).all()


def _needs_phase2(so: np.ndarray, de: np.ndarray, dist: np.ndarray) -> bool:
    """True when the components solved alone leave a consumer uncovered (all agents active)."""
    from lgtc.assign._bnb import branch_and_bound
    from lgtc.assign._kernels import greedy, value_of
    from lgtc.assign._prepare import _prepare
    from lgtc.assign._solve import _alone
    from lgtc.assign.exact import DEFAULT_PARAMS

    m = de.shape[0]
    pos = np.flatnonzero(so.sum(axis=1) > 0)
    z = so.shape[0] - pos.size
    _, s, sq, c, same, starts = _prepare(so, de, dist, pos)
    covered: set[int] = set()
    for r in range(starts.size - 1):
        sl = slice(starts[r], starts[r + 1])
        inc = greedy(s[sl], sq[sl], c[sl], de)
        ce, cid, rl, dmin = _alone(inc.size, m)
        _, a, _, _, _ = branch_and_bound(
            s[sl], sq[sl], c[sl], de, same[sl], ce, cid, rl, dmin, np.zeros(m, dtype=bool), 0,
            value_of(inc, s[sl], c[sl], de), inc, 1e-12, np.inf, DEFAULT_PARAMS,
        )  # fmt: skip
        covered |= set(a.tolist())
    return m - len(covered) > z


def test_exact_matches_scip_when_the_column_constraint_binds() -> None:
    """Medium instances where each component's own optimum leaves a consumer uncovered (the
    exact solver's phase 2): small supplies far from some consumers."""
    rng = np.random.default_rng(42)
    found = []
    while len(found) < 8:
        n, m = int(rng.integers(12, 19)), int(rng.integers(5, 8))
        so, de, dist = (x[0] for x in random_instances(rng, 1, n, m, 4, 2, 1))
        so *= rng.uniform(0.2, 0.6)  # small supplies: 1/de costs push agents to few consumers
        if _needs_phase2(so, de, dist):
            found.append((so, de, dist, np.ones(n, dtype=bool)))
    assert _compare(found) == 8
