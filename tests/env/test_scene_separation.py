"""The scene sampler's separation rounds: a k-d tree finds the close pairs of large scenes; the
scenes, and so the default task's random stream, are those of the dense rule; a crowded arena
whose rounds jam starts its agents on a jittered lattice, separated (docs/semantics.md §1)."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import pytest
import torch

from lgtc.env import EnvConfig, scenario
from lgtc.env.scenario import _too_close, sample_scene


def _digest(cfg: EnvConfig, b: int, seed: int) -> str:
    sc = sample_scene(cfg, b, torch.Generator().manual_seed(seed))
    h = hashlib.sha256()
    for t in (sc.agent_pos, sc.supply, sc.consumer_pos, sc.demand, sc.radius):
        h.update(t.numpy().tobytes())
    return h.hexdigest()[:16]


@pytest.mark.recorded
@pytest.mark.parametrize(
    ("N", "M", "b", "digest"),
    [
        (10, 4, 8, "ed7cab1078a7e3ae"),  # the default task
        (20, 8, 4, "e462dc6c9a6d8418"),
        (50, 20, 2, "75b76ac95cc00790"),
        (300, 75, 1, "6f84865d410f84a8"),  # agents through the tree, jammed: the lattice
    ],
)
def test_scenes_are_those_recorded_before_the_tree(N, M, b, digest) -> None:
    """Digests of the scenes of seed 7, recorded with the dense rule before the tree (the
    N = 300 one again when its jammed rounds gave way to the lattice; the smaller scenes never
    jam, so their random stream is unchanged)."""
    assert _digest(replace(EnvConfig(), n_agents=N, n_consumers=M), b, 7) == digest


def test_tree_and_dense_give_the_same_scenes(monkeypatch) -> None:
    cfg = replace(EnvConfig(), n_agents=400, n_consumers=100)  # agents and consumers: tree
    tree = sample_scene(cfg, 2, torch.Generator().manual_seed(3))
    monkeypatch.setattr(scenario, "SEPARATION_TREE_MIN_POINTS", 10**9)
    dense = sample_scene(cfg, 2, torch.Generator().manual_seed(3))
    for name in ("agent_pos", "consumer_pos", "supply", "demand", "radius"):
        assert torch.equal(getattr(tree, name), getattr(dense, name)), name


@pytest.mark.parametrize("dim", [2, 3])
def test_close_pairs_on_the_boundary(monkeypatch, dim: int) -> None:
    """Points exactly ``sep`` apart are not close (``<``); just below, they are (a grid of
    step ``sep = 1/8``: its differences are exact)."""
    sep = 0.125
    g = torch.Generator().manual_seed(dim)
    grid = torch.stack(torch.meshgrid(*[torch.arange(8, dtype=torch.float64) * sep] * dim,
                                      indexing="ij"), -1).reshape(1, -1, dim)  # fmt: skip
    pts = torch.cat([grid, 3 + torch.rand(1, 300, dim, generator=g, dtype=torch.float64)], 1)
    pts = torch.cat(
        [pts, grid.new_tensor([[[0.0] * dim, [sep * (1 - 1e-12)] + [0.0] * (dim - 1)]])], 1
    )
    got = _too_close(pts, sep)  # P >= SEPARATION_TREE_MIN_POINTS: the tree
    monkeypatch.setattr(scenario, "SEPARATION_TREE_MIN_POINTS", 10**9)
    assert torch.equal(got, _too_close(pts, sep))
    assert not got[0, : grid.shape[1]].any() and got[0, -1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_crowded_arena_starts_separated(seed: int) -> None:
    """At N = 300 the random rounds jam (about 160 colliding pairs were left at seed 10^6);
    the lattice separates every agent by ``collision_eps``, inside the arena."""
    cfg = replace(EnvConfig(), n_agents=300, n_consumers=4)
    sc = sample_scene(cfg, 2, torch.Generator().manual_seed(seed))
    d = (sc.agent_pos.unsqueeze(2) - sc.agent_pos.unsqueeze(1)).norm(dim=-1)
    d = d + 9 * torch.eye(cfg.n_agents, dtype=d.dtype)
    assert float(d.min()) >= cfg.collision_eps
    assert float(sc.agent_pos.abs().max()) <= 1.0


@pytest.mark.parametrize(
    ("P", "n", "side"), [(1, 2, 1), (4, 2, 2), (5, 2, 3), (300, 2, 18), (27, 3, 3)]
)
def test_lattice_spacing_is_the_sparsest_lattice_that_holds_p_sites(P, n, side) -> None:
    want = float("inf") if side == 1 else 2.0 / (side - 1)
    assert scenario.lattice_spacing(P, n, -1.0, 1.0) == want
    assert side**n >= P and (side == 1 or (side - 1) ** n < P)


def test_an_overfull_arena_stays_best_effort() -> None:
    """N = 1,000 agents cannot be 0.1 apart in [-1, 1]^2 (the lattice's spacing 0.065): the
    rounds' result stays, every agent inside the arena."""
    cfg = replace(EnvConfig(), n_agents=1000, n_consumers=250)
    assert scenario.lattice_spacing(1000, 2, -1.0, 1.0) < cfg.collision_eps
    sc = sample_scene(cfg, 1, torch.Generator().manual_seed(0))
    assert float(sc.agent_pos.abs().max()) <= 1.0
