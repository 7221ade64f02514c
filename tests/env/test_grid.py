"""The grid of cells (issue 22: ``_kernels.grid_nearest_k`` and ``grid_close_pairs``, taken
from ``graph.GRID_MIN_AGENTS`` agents on capped graphs) against the dense rules, bit for bit:
the support ``S`` and the adjacency (the ``topk`` rule, ties at the ``k``-th distance to the
lower index), the ``ClosePairs`` lists (order and values), and whole env runs (observations,
rewards, info, state) at N = 300 and 1000 with random and crowding actions and events; on
random scenes, lattices (ties), stacked agents (distance 0), agents on the arena's corners and
edges, disabled and isolated agents, NaN positions, both float dtypes and B > 1."""

from __future__ import annotations

import types
from dataclasses import fields, is_dataclass, replace

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv, graph
from lgtc.env.graph import (
    _grid_nearest,
    adjacency,
    grid_applies,
    left_normalize,
    pairwise_dist,
    support_matrix,
)
from lgtc.env.rewards import ClosePairs

pytestmark = pytest.mark.grid_kernel  # every test here takes the grid's path

LAYOUTS = ("uniform", "lattice", "stacked", "edges", "clusters", "nan")


def _dense_rule(pos: torch.Tensor, radius: float, active: torch.Tensor, k: int) -> torch.Tensor:
    """``adjacency``'s capped rule as torch computes it (``topk``, then ties by index)."""
    d = pairwise_dist(pos, pos)
    N = pos.shape[1]
    adj = (d <= radius) & active.unsqueeze(2) & active.unsqueeze(1) & ~torch.eye(N, dtype=bool)
    far = d.masked_fill(~adj, float("inf"))
    kth = far.topk(k, dim=-1, largest=False, sorted=False).values.amax(-1, keepdim=True)
    less, tie = far < kth, adj & (far == kth)
    near = adj & (less | (tie & (tie.cumsum(-1) <= k - less.sum(-1, keepdim=True))))
    return near.to(pos.dtype)


def _positions(B: int, N: int, layout: str, dtype: torch.dtype, g: torch.Generator):
    """``[B, N, 2]`` scenes in the arena ``[-1, 1]^2`` of each layout."""
    pos = torch.rand(B, N, 2, generator=g, dtype=dtype) * 2 - 1
    if layout == "lattice":  # many exactly equal distances
        pos = (pos / 0.1).round() * 0.1
    elif layout == "stacked":  # groups of agents on one point (distance-0 ties)
        pos = pos[:, torch.randint(0, max(1, N // 8), (N,), generator=g)]
    elif layout == "edges":  # on the corners and edges, as the clamp leaves them
        pos = (pos * 1.5).clamp(-1.0, 1.0)
    elif layout == "clusters":  # dense clusters, isolated agents far from them
        pos = (
            pos * 0.05 + torch.tensor([[0.8, -0.8], [-0.7, 0.6]], dtype=dtype)[torch.arange(N) % 2]
        )
        pos[:, :: max(1, N // 10)] = (
            torch.rand(B, len(range(0, N, max(1, N // 10))), 2, generator=g, dtype=dtype) * 2 - 1
        )
    elif layout == "nan":
        pos[:, :: max(1, N // 13), torch.arange(len(range(0, N, max(1, N // 13)))) % 2] = float(
            "nan"
        )
    return pos.contiguous()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", LAYOUTS)
def test_grid_graph_is_the_dense_rule(layout: str, dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(22)
    for N in (256, 300, 600):  # from the threshold to a grid of many cells
        pos = _positions(2, N, layout, dtype, g)
        active = torch.rand(2, N, generator=g) > 0.15
        active[1, : N // 2] = False  # a batch row with half the team out
        d = pairwise_dist(pos, pos)
        for radius in (0.02, 0.1, 0.3, 1.0, 4.0):  # 0.1, 0.3: lattice distances; 0.02: few
            for k in (1, 2, 16, 40):
                assert grid_applies(pos, radius, active, k)
                want = _dense_rule(pos, radius, active, k)
                assert torch.equal(adjacency(pos, radius, active, max_neighbors=k), want)
                S = support_matrix(pos, radius, active, max_neighbors=k)
                assert S.dtype == dtype
                assert torch.equal(S, left_normalize(want)), (N, radius, k)
                assert torch.equal(S, support_matrix(pos, radius, active, d, k))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", LAYOUTS)
def test_grid_close_pairs_are_the_dense_lists(layout: str, dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(5)
    for N in (3, 40, 300, 600):
        pos = _positions(3, N, layout, dtype, g)
        active = torch.rand(3, N, generator=g) > 0.1
        active[2] = False
        active[2, :2] = True  # one pair left in the third env
        d = pairwise_dist(pos, pos)
        for eps in (0.0, 1e-6, 0.05, 0.1, 0.11, 0.3, 3.0):
            want, got = ClosePairs.of(d, active, eps), ClosePairs.near(pos, active, eps)
            for a, b in zip(want, got, strict=True):
                assert a.dtype == b.dtype and torch.equal(a, b), (N, eps)
            if eps == 0.1 and layout == "uniform" and N == 600:
                assert len(want.b) > 100


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_grid_kernel_on_small_and_degenerate_scenes(dtype: torch.dtype) -> None:
    """The kernel itself at sizes below the threshold and on scenes with one point, one
    line, one active agent, or none finite."""
    g = torch.Generator().manual_seed(1)
    scenes = [torch.rand(2, N, 2, generator=g, dtype=dtype) * 2 - 1 for N in (3, 5, 17, 60)]
    scenes.append(torch.zeros(1, 50, 2, dtype=dtype))  # all on one point
    line = torch.rand(1, 80, 2, generator=g, dtype=dtype)
    line[..., 1] = 0.25
    scenes += [line, torch.full((1, 30, 2), float("nan"), dtype=dtype)]
    for pos in scenes:
        B, N = pos.shape[:2]
        for active in (torch.rand(B, N, generator=g) > 0.2, torch.arange(N).expand(B, N) == 1):
            for radius, k in ((0.1, 1), (0.5, 2), (3.0, 4), (3.0, N)):
                got = _grid_nearest(pos, radius, active, k, normalize=True)
                assert torch.equal(got, left_normalize(_dense_rule(pos, radius, active, min(k, N))))
            for eps in (0.05, 0.5):
                want = ClosePairs.of(pairwise_dist(pos, pos), active, eps)
                got = ClosePairs.near(pos, active, eps)
                assert all(torch.equal(a, b) for a, b in zip(want, got, strict=True))


def test_grid_applies_only_where_measured() -> None:
    pos = torch.rand(1, 300, 2) * 2 - 1
    act = torch.ones(1, 300, dtype=torch.bool)
    assert grid_applies(pos, 1.0, act, 16)
    assert not grid_applies(pos, 1.0, act, None)  # uncapped: the dense path
    assert grid_applies(pos, 1.0, act, 298)
    assert not grid_applies(pos, 1.0, act, 299)  # k >= N - 1: uncapped
    assert not grid_applies(pos[:, :200].contiguous(), 1.0, act[:, :200], 16)  # small N
    assert not grid_applies(pos, float("inf"), act, 16)
    assert not grid_applies(torch.rand(1, 300, 3), 1.0, act, 16)  # 3 coordinates
    assert not grid_applies(pos.half(), 1.0, act, 16)
    assert not grid_applies((torch.rand(1, 600, 2) * 2 - 1)[:, ::2], 1.0, act, 16)  # strided
    assert not grid_applies(pos.requires_grad_(), 1.0, act, 16)


def _tape(grid_env: ResourceEnv, dense_env: ResourceEnv) -> None:
    """The dense env replays the grid env's assignments: the 'bounded' solver of large N
    stops at a time limit, so two runs need not solve alike; what is compared is the step."""
    tape: list = []
    solve = grid_env._solve_assignment

    def record(self, idx, hidden, dist=None):
        solve(idx, hidden, dist)
        tape.append((idx.clone(), self.assignment[idx].clone(), self.assign_optimal[idx].clone(),
                     self.assign_gap[idx].clone()))  # fmt: skip

    def replay(self, idx, hidden, dist=None):
        i, a, o, gap = tape.pop(0)
        assert torch.equal(i, idx)
        self.assignment[idx], self.assign_optimal[idx], self.assign_gap[idx] = a, o, gap

    grid_env._solve_assignment = types.MethodType(record, grid_env)
    dense_env._solve_assignment = types.MethodType(replay, dense_env)
    for name in ("assignment", "assign_optimal", "assign_gap"):
        getattr(dense_env, name).copy_(getattr(grid_env, name))


def _same(a, b, where: str) -> None:
    """``a`` and ``b`` equal bit for bit (tensors, dicts of them, or ``Obs``)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, tuple) and a and isinstance(a[0], torch.Tensor):  # Neighbors
        for x, y in zip(a, b, strict=True):
            _same(x, y, where)
    elif not is_dataclass(a):
        assert a == b, where
    else:
        for f in fields(a):
            if f.name == "neighbors" and (a.neighbors is None) != (b.neighbors is None):
                continue  # S in the form of lists on one side only: compared as S
            _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")


RUNS = {
    "N300-events": (replace(EnvConfig(), n_agents=300, n_consumers=75, event_kinds=(
        "drain", "loss", "join", "demand"), max_steps=60), 2, 60, "crowd"),
    "N300-discharging-margin": (replace(EnvConfig(), n_agents=300, n_consumers=75,
        modes=(1, 1, 1, 0), discharging=True, discharge_rate=0.5, observe_coverage=True,
        random_drain_prob=0.02, reward=replace(EnvConfig().reward, collision_margin=0.5)),
        2, 40, "random"),
    "N1000-events": (replace(EnvConfig(), n_agents=1000, n_consumers=250, event_kinds=(
        "drain", "loss", "join", "demand"), max_steps=40), 1, 40, "crowd"),
    "N1000-random": (replace(EnvConfig(), n_agents=1000, n_consumers=250), 1, 25, "random"),
}  # fmt: skip


def _actions(env: ResourceEnv, how: str, gen: torch.Generator) -> torch.Tensor:
    """Random actions, or towards the assigned consumer with noise (crowds: collisions)."""
    u = torch.randn(env.pos.shape, generator=gen, dtype=env.dtype)
    if how != "random":
        tgt = env.consumer_pos.gather(
            1, env.assignment.clamp_min(0).unsqueeze(-1).expand(-1, -1, 2)
        )
        u = 20 * (tgt - env.pos) + 0.3 * u
    return u * (0.999 / u.norm(dim=-1, keepdim=True).clamp_min(1.0))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("run", list(RUNS))
def test_grid_and_dense_env_runs_agree(run: str, dtype: torch.dtype, monkeypatch) -> None:
    base, B, steps, how = RUNS[run]
    cfg = replace(base, comm_max_neighbors=16, assign_solver="auto", assign_time_limit=0.01,
                  assign_event_time_limit=0.005)  # fmt: skip
    envs = [ResourceEnv(cfg, batch_size=B, dtype=dtype, seed=3) for _ in range(2)]
    _tape(*envs)
    calls = {"grid": 0}
    near = ClosePairs.near

    def counted(*args):
        calls["grid"] += 1
        return near(*args)

    monkeypatch.setattr(ClosePairs, "near", staticmethod(counted))
    gen = torch.Generator().manual_seed(0)
    n_coll = 0
    for t in range(steps):
        u = _actions(envs[0], how, gen)
        out = envs[0].step(u)  # the grid (N >= GRID_MIN_AGENTS)
        with monkeypatch.context() as m:
            m.setattr(graph, "GRID_MIN_AGENTS", 10**9)  # the dense path
            ref = envs[1].step(u)
        for a, b, name in zip(out, ref, ("obs", "reward", "terminated", "truncated", "info")):
            _same(a, b, f"step {t} {name}")
        _same(envs[0].state_dict(), envs[1].state_dict(), f"step {t} state")
        n_coll += int(out[4]["collisions"].sum())
        if t % 10 == 0 or t == steps - 1:
            obs = envs[0].observe()
            with monkeypatch.context() as m:
                m.setattr(graph, "GRID_MIN_AGENTS", 10**9)
                _same(obs, envs[1].observe(), f"observe {t}")
    assert calls["grid"] == steps  # every step took the grid
    assert n_coll > 0 or how == "random"
