"""lgtc.assign, method "exact": optimality against brute force, feasibility, API contract."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch
from assign_helpers import brute_force, general_instance, literal_objective

from lgtc.assign import AssignResult, solve_assignment
from lgtc.assign.instances import random_instances


def _solve1(so, de, dist, act, **kw) -> AssignResult:
    t = torch.from_numpy
    return solve_assignment(t(so[None]), t(de[None]), t(dist[None]), t(act[None]), **kw)


def _check_feasible(res: AssignResult, act: np.ndarray, m: int) -> None:
    """Row constraint (one consumer per active agent), column constraint, -1 when inactive."""
    a = res.assignment.numpy()
    assert a.dtype == np.int64
    for b in range(a.shape[0]):
        assert (a[b][~act[b]] == -1).all()
        got = a[b][act[b]]
        assert ((got >= 0) & (got < m)).all()
        if act[b].sum() >= m:
            assert set(got.tolist()) == set(range(m))


def _cases(rng: np.random.Generator, count: int):
    """Small instances (N <= 7, M <= 3) covering the special structures of the brief."""
    for t in range(count):
        kind = t % 6
        n = int(rng.integers(1, 8))
        m = int(rng.integers(1, min(n, 3) + 1))
        k = int(rng.integers(1, 4))
        if kind == 1:  # N = M
            m = min(n, 3)
            n = m
        if kind == 2:  # one kind
            k = 1
        so, de, dist, act = general_instance(rng, n, m, k)
        if kind == 3:  # zero-supply agents
            so[rng.random(n) < 0.5] = 0.0
        if kind == 4:  # fewer active agents than consumers
            m = 3
            n = max(n, 2)
            so, de, dist, act = general_instance(rng, n, m, k)
            act = np.zeros(n, dtype=bool)
            act[rng.choice(n, size=int(rng.integers(0, 3)), replace=False)] = True
        if kind == 5:  # exact duplicates of one agent: ties
            so[:] = so[0]
            dist[:] = dist[0]
        yield so, de, dist, act


def test_exact_matches_brute_force() -> None:
    rng = np.random.default_rng(20240601)
    count = 0
    for so, de, dist, act in _cases(rng, 360):
        res = _solve1(so, de, dist, act)
        _check_feasible(res, act[None], de.shape[0])
        best = brute_force(so, de, dist, act)
        got = float(res.objective[0])
        assert got == pytest.approx(best, rel=1e-9, abs=1e-12)
        assert got == pytest.approx(
            float(literal_objective(so, de, dist, res.assignment.numpy()[0]))
        )
        assert bool(res.optimal[0]) and float(res.gap[0]) == 0.0
        count += 1
    assert count == 360


def test_reset_like_instances_feasible_and_consistent() -> None:
    rng = np.random.default_rng(7)
    for n, m, k, ra in [(4, 4, 4, 1), (10, 4, 4, 1), (20, 6, 4, 1), (40, 10, 4, 1), (12, 5, 6, 3)]:
        so, de, dist = random_instances(rng, 8, n, m, k, 2, ra)
        act = np.ones((8, n), dtype=bool)
        act[::3, 0] = False
        res = solve_assignment(*map(torch.from_numpy, (so, de, dist, act)))
        _check_feasible(res, act, m)
        assert res.optimal.all() and (res.gap == 0).all()
        a = res.assignment.numpy()
        for b in range(8):
            want = literal_objective(so[b], de[b], dist[b], a[b])
            assert float(res.objective[b]) == pytest.approx(float(want), rel=1e-12)
        # batched and one-by-one solves agree
        for b in range(0, 8, 3):
            one = _solve1(so[b], de[b], dist[b], act[b])
            assert float(one.objective[0]) == pytest.approx(float(res.objective[b]), rel=1e-9)


def test_regression_negative_component_value() -> None:
    """Kind 0 alone is worth less than nothing delivered (negative "delta" value): its
    search must not take 0 as a lower bound. Found by a random comparison with SCIP."""
    so = np.zeros((9, 2))
    so[[0, 2, 3, 5], 0] = [0.2365, 0.2138, 0.2307, 0.1781]
    so[[1, 4, 6, 7, 8], 1] = [0.1629, 0.0997, 0.2175, 0.225, 0.1337]
    de = np.array([[0.8892, 0.8402], [0.8145, 0.9798], [0.991, 0.5852], [0.8509, 0.5133]])
    de = np.vstack([de, [0.5441, 0.6459]])
    dist = np.array(
        [
            [1.7838, 1.6993, 0.9727, 0.7249, 2.2583],
            [1.1266, 1.1857, 0.5807, 0.5782, 1.7471],
            [0.9976, 0.7802, 0.052, 0.266, 1.3372],
            [0.5055, 0.5337, 0.4674, 0.7581, 1.0713],
            [0.379, 0.9678, 1.1295, 1.3924, 1.2891],
            [0.465, 0.369, 0.5191, 0.8244, 0.9073],
            [0.0246, 0.6247, 0.9892, 1.2867, 0.9148],
            [1.54, 1.3871, 0.6579, 0.3903, 1.9393],
            [0.7424, 1.2029, 1.0667, 1.2552, 1.6389],
        ]
    )
    act = np.ones(9, dtype=bool)
    res = _solve1(so, de, dist, act)
    assert float(res.objective[0]) == pytest.approx(brute_force(so, de, dist, act), rel=1e-12)
    # the kind-0 agents alone (no column constraint: 4 agents, 5 consumers)
    sub = _solve1(so[[0, 2, 3, 5]], de, dist[[0, 2, 3, 5]], np.ones(4, dtype=bool))
    want = brute_force(so[[0, 2, 3, 5]], de, dist[[0, 2, 3, 5]], np.ones(4, dtype=bool))
    assert float(sub.objective[0]) == pytest.approx(want, rel=1e-12)


def test_no_active_agent() -> None:
    rng = np.random.default_rng(1)
    so, de, dist, _ = general_instance(rng, 5, 3, 2)
    res = _solve1(so, de, dist, np.zeros(5, dtype=bool))
    assert (res.assignment == -1).all()
    assert float(res.objective[0]) == pytest.approx(float((de**2).sum()))
    assert bool(res.optimal[0]) and float(res.gap[0]) == 0.0


def test_fewer_active_than_consumers_drops_column_constraint() -> None:
    # two agents, three consumers: both agents are best at consumer 0 (it demands their kind)
    so = np.array([[0.5, 0.0], [0.5, 0.0]])
    de = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    dist = np.array([[0.1, 1.0, 1.0], [0.1, 1.0, 1.0]])
    scip = importlib.util.find_spec("pyscipopt") is not None  # the lgtc[scip] extra
    for method in ("exact", "scip") if scip else ("exact",):
        res = _solve1(so, de, dist, np.ones(2, dtype=bool), method=method)
        assert res.assignment[0].tolist() == [0, 0]
        assert bool(res.optimal[0])
    # with a third agent the column constraint is back: every consumer is served
    so3 = np.vstack([so, [0.0, 0.3]])
    dist3 = np.vstack([dist, [1.0, 0.2, 0.3]])
    res = _solve1(so3, de, dist3, np.ones(3, dtype=bool))
    assert sorted(res.assignment[0].tolist()) == [0, 1, 2]


def test_zero_supply_agents_fill_uncovered_consumers() -> None:
    # one real agent, two zero-supply agents, three consumers: the zeros cover the others
    so = np.array([[0.8, 0.0], [0.0, 0.0], [0.0, 0.0]])
    de = np.array([[0.8, 0.0], [0.0, 0.5], [0.0, 0.5]])
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    q = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    dist = np.linalg.norm(p[:, None] - q[None], axis=-1)
    res = _solve1(so, de, dist, np.ones(3, dtype=bool))
    assert res.assignment[0].tolist() == [0, 2, 1]  # each zero agent takes its nearest gap
    assert float(res.objective[0]) == pytest.approx(0.5 + 1.0)  # l1 = 0.25 + 0.25, l2 = 1


def test_dtypes_devices_and_empty_batches() -> None:
    rng = np.random.default_rng(3)
    so, de, dist = random_instances(rng, 3, 6, 3)
    res64 = solve_assignment(*map(torch.from_numpy, (so, de, dist)))
    res32 = solve_assignment(*(torch.from_numpy(x).float() for x in (so, de, dist)))
    assert res32.assignment.dtype == torch.long and res32.objective.dtype == torch.float64
    assert res32.optimal.dtype == torch.bool and res32.gap.dtype == torch.float64
    assert res64.assignment.shape == (3, 6) and res64.objective.shape == (3,)
    assert torch.allclose(res32.objective, res64.objective, rtol=1e-5)
    half = solve_assignment(*(torch.from_numpy(x).to(torch.bfloat16) for x in (so, de, dist)))
    assert half.optimal.all() and half.objective.dtype == torch.float64
    grad = torch.from_numpy(so).requires_grad_(True)
    assert torch.equal(
        solve_assignment(grad, *map(torch.from_numpy, (de, dist))).objective, res64.objective
    )
    assert res64.assignment.device == torch.device("cpu")
    empty = solve_assignment(torch.zeros(0, 6, 4), torch.zeros(0, 3, 4), torch.zeros(0, 6, 3))
    assert empty.assignment.shape == (0, 6) and empty.objective.shape == (0,)
    none = solve_assignment(torch.zeros(2, 0, 4), torch.ones(2, 3, 4), torch.zeros(2, 0, 3))
    assert none.assignment.shape == (2, 0) and none.optimal.all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "gurobi"}, "method.*exact.*scip"),
        ({"supply": torch.ones(2, 4, 3)}, "supply"),
        ({"supply": torch.ones(1, 4)}, "supply"),
        ({"demand": torch.ones(1, 2, 5)}, "demand"),
        ({"dist": torch.ones(1, 4, 3)}, "dist"),
        ({"supply": torch.full((1, 4, 3), float("nan"))}, "supply.*NaN"),
        ({"demand": -torch.ones(1, 2, 3)}, "demand.*negative"),
        ({"dist": torch.full((1, 4, 2), float("inf"))}, "dist"),
        ({"active": torch.ones(1, 3, dtype=torch.bool)}, "active"),
        ({"time_limit": -1.0}, "time_limit"),
    ],
)
def test_bad_inputs_name_the_argument(kwargs: dict, match: str) -> None:
    args = {
        "supply": torch.ones(1, 4, 3),
        "demand": torch.ones(1, 2, 3),
        "dist": torch.ones(1, 4, 2),
        "active": None,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        solve_assignment(**args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"supply": np.ones((1, 4, 3))}, "supply"),
        ({"active": torch.ones(1, 4)}, "active"),
        ({"dist": torch.ones(1, 4, 2, dtype=torch.long)}, "dist"),
        ({"time_limit": "1"}, "time_limit"),
    ],
)
def test_bad_types_name_the_argument(kwargs: dict, match: str) -> None:
    args = {
        "supply": torch.ones(1, 4, 3),
        "demand": torch.ones(1, 2, 3),
        "dist": torch.ones(1, 4, 2),
    }
    args.update(kwargs)
    with pytest.raises(TypeError, match=match):
        solve_assignment(**args)


def test_time_limit_flags_are_consistent() -> None:
    """A time limit on hard instances: the result is feasible, and either proven optimal
    (gap 0) or flagged with a positive gap that bounds the true optimum from below. The limit
    (1 ns) has passed at the search's first check on any machine, however fast."""
    rng = np.random.default_rng(11)
    so, de, dist = random_instances(rng, 4, 40, 10, 6, 3, 3)
    t = [torch.from_numpy(x) for x in (so, de, dist)]
    quick = solve_assignment(*t, time_limit=1e-9)
    _check_feasible(quick, np.ones((4, 40), dtype=bool), 10)
    assert ((quick.gap == 0) == quick.optimal).all()
    assert (~quick.optimal).any(), "expected at least one instance stopped by the time limit"
    full = solve_assignment(*t, time_limit=60.0)
    assert full.optimal.all()
    lower = quick.objective - quick.gap
    assert (lower <= full.objective + 1e-9).all()
    assert (quick.objective >= full.objective - 1e-9).all()
