"""The pruned local search of the 'bounded' solver (``lgtc.assign._pruned``) gives the unpruned
search's assignment bit for bit: on the kernels, through ``solve_assignment`` (the same
objective and bound), and in the env's mid-episode warm reassignments with events."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from assign_helpers import general_instance

from lgtc.assign import bounded, solve_assignment
from lgtc.assign._kernels import greedy, local_search
from lgtc.assign._pruned import local_search_pruned
from lgtc.assign.instances import random_instances
from lgtc.assign.problem import agent_costs
from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.env import EnvConfig, ResourceEnv


def _sorted(so, de, dist):
    """The heuristic's inputs in its order (decreasing ``|so_i|^2``), as ``heuristic_assignment``."""
    c = agent_costs(so, de, dist)
    q = (so**2).sum(1)
    order = np.argsort(-q, kind="stable")
    return (np.ascontiguousarray(x[order]) for x in (so, q, c))


def _both(a0, so, q, c, de, rounds):
    tol = 1e-10 * max(1.0, float((de**2).sum()))
    x, y = a0.copy(), a0.copy()
    local_search(x, so, q, c, de, so.shape[0] >= de.shape[0], 0, tol, rounds)
    local_search_pruned(y, so, q, c, de, so.shape[0] >= de.shape[0], 0, tol, rounds)
    return x, y


def test_pruned_search_equals_the_full_one_on_varied_instances():
    """Reset-like instances to (300, 75) and general ones (zero supplies, duplicate agents,
    one kind), from the greedy start and from a perturbed local optimum, to a local optimum
    and for 1 or 2 rounds: the same assignment, and the search does move agents."""
    rng = np.random.default_rng(3)
    moved = 0
    cases = [(n, m, "reset") for n, m in ((12, 4), (60, 15), (300, 75))]
    cases += [(int(rng.integers(4, 80)), int(rng.integers(2, 20)), "general") for _ in range(30)]
    for n, m, kind in cases:
        if kind == "reset":
            so, de, dist = (x[0] for x in random_instances(rng, 1, n, m))
            de = np.maximum(de, 0.01)
        else:
            so, de, dist, _ = general_instance(rng, n, m, int(rng.integers(1, 5)))
        so, q, c = _sorted(so, de, dist)
        start = greedy(so, q, c, de)
        x, y = _both(start, so, q, c, de, -1)
        assert np.array_equal(x, y), (n, m, kind)
        moved += int((x != start).sum())
        perturbed = x.copy()
        pick = rng.choice(n, max(1, n // 10), replace=False)
        perturbed[pick] = rng.integers(0, m, pick.size)
        for rounds in (1, 2, -1):
            x, y = _both(perturbed, so, q, c, de, rounds)
            assert np.array_equal(x, y), (n, m, kind, rounds)
    assert moved > 100


def test_solve_assignment_is_unchanged_by_the_pruning(monkeypatch):
    """Cold and warm 'bounded' solves (the bound's iterations not cut by a clock): the same
    assignment, objective and gap with either search."""
    rng = np.random.default_rng(8)
    so, de, dist = random_instances(rng, 4, 200, 50)
    act = np.ones((4, 200), dtype=bool)
    act[2, :30] = False
    args = [torch.from_numpy(x) for x in (so, np.maximum(de, 0.01), dist, act)]
    out = {}
    for pruned in (True, False):
        monkeypatch.setattr(bounded, "PRUNED_SEARCH", pruned)
        cold = solve_assignment(*args, method="bounded", rel_gap=0.0)
        start = cold.assignment.clone()
        start[:, ::7] = -1  # agents to place
        warm = solve_assignment(*args[:1], args[1] * 0.7, *args[2:], method="bounded",
                                rel_gap=0.0, start=start)  # fmt: skip
        out[pruned] = (cold, warm)
    for a, b in zip(out[True], out[False], strict=True):
        assert torch.equal(a.assignment, b.assignment)
        assert torch.equal(a.objective, b.objective) and torch.equal(a.gap, b.gap)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_env_reassignments_are_unchanged_by_the_pruning(monkeypatch, seed):
    """Two envs on the same seed with the 'bounded' solver and events, the same heuristic
    actions, one with each search: the same assignment after every step (deliveries and
    events both reassign, warm from the last assignment)."""
    cfg = EnvConfig(
        n_agents=80, n_consumers=20, max_steps=60, assign_solver="bounded",
        event_kinds=("drain", "loss", "join", "demand"), event_window=(0.2, 0.6),
    )  # fmt: skip
    envs = {p: ResourceEnv(cfg, batch_size=2, seed=seed) for p in (True, False)}
    pol = NearestDemandHeuristic(cfg)
    obs = {p: e.observe() for p, e in envs.items()}
    changes = 0
    for _ in range(cfg.max_steps):
        prev = envs[True].assignment.clone()
        for p, env in envs.items():
            monkeypatch.setattr(bounded, "PRUNED_SEARCH", p)
            obs[p] = env.step(pol(env, obs[p]))[0]
        assert torch.equal(envs[True].assignment, envs[False].assignment)
        assert torch.equal(envs[True].pos, envs[False].pos)
        changes += int((envs[True].assignment != prev).sum())
    assert changes > 0
    assert (envs[True].event_kind >= 0).all()
