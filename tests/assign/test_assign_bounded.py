"""lgtc.assign, methods "bounded" and "auto": feasible answers, valid gaps, the exact optimum."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from assign_helpers import brute_force, general_instance, literal_objective

from lgtc.assign import solve_assignment
from lgtc.assign.instances import random_instances


def _t(*xs: np.ndarray) -> list[torch.Tensor]:
    return [torch.from_numpy(x) for x in xs]


def _feasible(a: np.ndarray, act: np.ndarray, m: int) -> bool:
    """One consumer per active agent, -1 for inactive ones, every consumer covered when the
    active agents allow it."""
    got = a[act]
    ok = (a[~act] == -1).all() and ((got >= 0) & (got < m)).all()
    return bool(ok and (act.sum() < m or set(got.tolist()) == set(range(m))))


def test_bounded_feasible_and_gap_valid_against_brute_force() -> None:
    """On instances small enough to enumerate: the answer is feasible, its objective is that
    of its assignment, never below the optimum, and ``objective - gap`` (the proven lower
    bound) never above it; where it claims optimality it has the optimum."""
    rng = np.random.default_rng(11)
    hits = 0
    for t in range(150):
        n = int(rng.integers(1, 8))
        m = int(rng.integers(1, min(n, 3) + 1))
        so, de, dist, act = general_instance(rng, n, m, int(rng.integers(1, 4)))
        res = solve_assignment(*_t(so[None], de[None], dist[None], act[None]), method="bounded")
        a = res.assignment.numpy()[0]
        assert _feasible(a, act, m), t
        best = brute_force(so, de, dist, act)
        obj, gap = float(res.objective[0]), float(res.gap[0])
        assert obj == pytest.approx(float(literal_objective(so, de, dist, a)), rel=1e-12)
        assert obj >= best - 1e-9 * max(1.0, best)
        assert gap >= 0.0 and obj - gap <= best + 1e-9 * max(1.0, best)
        if bool(res.optimal[0]):
            assert gap == 0.0 and obj == pytest.approx(best, rel=1e-9, abs=1e-12)
        hits += obj <= best + 1e-9 * max(1.0, best)
    assert hits >= 100  # the heuristic finds the optimum on most of these small instances


def test_bounded_against_exact_on_reset_like_instances() -> None:
    """Reset-like instances up to N = 40 (the exact solver's range): bounded objective >= the
    exact optimum >= bounded lower bound, and within a few percent of it."""
    rng = np.random.default_rng(5)
    for n, m in [(10, 4), (20, 6), (40, 10)]:
        so, de, dist = random_instances(rng, 6, n, m)
        act = np.ones((6, n), dtype=bool)
        act[1, :3] = False
        args = _t(so, de, dist, act)
        ex = solve_assignment(*args, method="exact")
        bd = solve_assignment(*args, method="bounded", time_limit=5.0)
        assert ex.optimal.all()
        for b in range(6):
            assert _feasible(bd.assignment.numpy()[b], act[b], m)
        opt, obj, lower = ex.objective, bd.objective, bd.objective - bd.gap
        assert (obj >= opt - 1e-9 * opt).all() and (lower <= opt + 1e-9 * opt).all()
        assert ((obj - opt) / opt).max() < 0.05


def test_bounded_proves_optimality_when_the_relaxation_is_tight() -> None:
    """Each agent sits on a consumer and brings exactly its demand: l1 = 0 at that vertex and
    the relaxation has no better point, so the Frank-Wolfe bound closes the gap."""
    de = np.array([[0.8, 0.0], [0.0, 0.6], [0.5, 0.0]])
    so = de.copy()
    dist = 3.0 * (1.0 - np.eye(3))  # far enough that no other consumer is cheaper in l2
    res = solve_assignment(*_t(so[None], de[None], dist[None]), method="bounded")
    assert res.assignment[0].tolist() == [0, 1, 2]
    assert bool(res.optimal[0]) and float(res.gap[0]) == 0.0
    assert float(res.objective[0]) == pytest.approx(3.0)  # l2 = sum so / de, one per agent


def test_auto_is_exact_up_to_the_threshold_and_bounded_above() -> None:
    rng = np.random.default_rng(2)
    so, de, dist = random_instances(rng, 4, 12, 4)
    act = np.ones((4, 12), dtype=bool)
    act[2:, 6:] = False  # instances 2, 3: six active agents
    args = _t(so, de, dist, act)
    ex = solve_assignment(*args, method="exact")
    auto = solve_assignment(*args, method="auto")
    for f in ("assignment", "objective", "optimal", "gap"):
        assert torch.equal(getattr(auto, f), getattr(ex, f))  # bit-identical below threshold
    mixed = solve_assignment(*args, method="auto", exact_max_agents=8)
    bd = solve_assignment(*args, method="bounded")
    assert torch.equal(mixed.assignment[2:], ex.assignment[2:])  # 6 active: exact
    assert torch.equal(mixed.assignment[:2], bd.assignment[:2])  # 12 active: bounded
    assert torch.equal(mixed.gap[:2], bd.gap[:2])


def test_bounded_large_instance_reports_gap(monkeypatch) -> None:
    """N = 300, M = 75 (beyond the exact solver): feasible, with a finite relative gap. The
    bound stops at an iteration budget (200 Frank-Wolfe iterations), not at the clock, so the
    gap is the same on any machine; the time limit is one no machine reaches."""
    from lgtc.assign import bounded

    monkeypatch.setattr(bounded, "MAX_ITER", 200)
    rng = np.random.default_rng(0)
    so, de, dist = random_instances(rng, 1, 300, 75)
    res = solve_assignment(*_t(so, de, dist), method="auto", time_limit=600.0)
    assert _feasible(res.assignment.numpy()[0], np.ones(300, dtype=bool), 75)
    rel = float(res.gap[0] / res.objective[0])
    assert 0.0 <= rel < 0.2 and not bool(res.optimal[0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "highs"}, "method.*bounded.*auto"),
        ({"rel_gap": -1.0}, "rel_gap"),
        ({"exact_max_agents": -1}, "exact_max_agents"),
        ({"exact_max_agents": 2.5}, "exact_max_agents"),
    ],
)
def test_bad_arguments(kwargs, match) -> None:
    args = [torch.ones(1, 4, 2), torch.ones(1, 2, 2), torch.ones(1, 4, 2)]
    with pytest.raises((ValueError, TypeError), match=match):
        solve_assignment(*args, **kwargs)


def test_warm_start_keeps_a_good_assignment_and_repairs_coverage() -> None:
    """From the cold answer, a warm start returns an assignment no worse (local search only
    improves); from a start that leaves consumers uncovered it still returns a feasible one."""
    rng = np.random.default_rng(4)
    so, de, dist = random_instances(rng, 2, 60, 15)
    args = _t(so, de, dist)
    cold = solve_assignment(*args, method="bounded")
    warm = solve_assignment(*args, method="bounded", start=cold.assignment)
    assert (warm.objective <= cold.objective + 1e-12).all()
    bad = torch.zeros(2, 60, dtype=torch.long)  # everyone at consumer 0
    bad[1, :30] = -1  # half of them to place
    fixed = solve_assignment(*args, method="bounded", start=bad)
    for b in range(2):
        assert _feasible(fixed.assignment.numpy()[b], np.ones(60, dtype=bool), 15)
    with pytest.raises(ValueError, match="start"):
        solve_assignment(*args, method="bounded", start=torch.full((2, 60), 15))
