"""Theorem 2 (paper §III.B): agents that select the same consumer converge to one cluster
trajectory when S has constant row sums inside the cluster blocks (Assumption 3)."""

from __future__ import annotations

import pytest
import torch
from lgtc_testkit import net64, random_cell, random_obs, replace

from lgtc.models import ModelConfig


def equitable_support(groups: list[int], links: list[tuple[int, int]]) -> torch.Tensor:
    """``[1, N, N]`` D^-1 A: complete inside every group, complete bipartite between linked
    groups. Every agent of a group has the same neighbour counts per group, so each block of
    S has constant row sums (an equitable partition)."""
    gid = torch.cat([torch.full((n,), g) for g, n in enumerate(groups)])
    linked = torch.eye(len(groups), dtype=torch.bool)
    for a, b in links:
        linked[a, b] = linked[b, a] = True
    A = linked[gid][:, gid] & ~torch.eye(len(gid), dtype=torch.bool)
    A = A.double()
    return (A / A.sum(-1, keepdim=True)).unsqueeze(0)


def spread(x: torch.Tensor, idx: list[int]) -> float:
    g = x[:, idx]
    return (g.amax(dim=1) - g.amin(dim=1)).max().item()


def test_cell_states_cluster_by_gate_with_switching_equitable_graphs() -> None:
    gen = torch.Generator().manual_seed(0)
    groups = [4, 3, 2]
    N, F = sum(groups), 12
    members = [list(range(sum(groups[:g]), sum(groups[: g + 1]))) for g in range(len(groups))]
    graphs = [
        equitable_support(groups, [(0, 1)]),
        equitable_support(groups, [(0, 1), (1, 2)]),
        equitable_support(groups, [(0, 2)]),
        equitable_support(groups, []),
    ]
    cell = random_cell(gen, F=F, h=0.3, coupling=1.0)
    with torch.no_grad():
        cell.tau_raw.uniform_(-1.0, 1.0, generator=gen)
    x = torch.rand(1, N, F, generator=gen, dtype=torch.float64) * 2 - 1
    start = [spread(x, m) for m in members]
    with torch.no_grad():
        for t in range(400):
            f_group = torch.rand(len(groups), F, generator=gen, dtype=torch.float64) * 2
            f = torch.cat([f_group[g].expand(n, F) for g, n in enumerate(groups)]).unsqueeze(0)
            x = cell.ode_step(x, graphs[t % len(graphs)], f)
    for m, s0 in zip(members, start):
        assert s0 > 0.5
        assert spread(x, m) < 1e-3
    # distinct gates -> distinct clusters (the groups do not merge)
    centers = torch.stack([x[0, m].mean(0) for m in members])
    assert torch.cdist(centers, centers).fill_diagonal_(1.0).min() > 1e-2


def test_cell_row_sum_mismatch_breaks_exact_agreement() -> None:
    """The Remark after Assumption 3: with unequal row sums inside a cluster the agents still
    approach each other but keep a bounded, non-zero difference."""
    gen = torch.Generator().manual_seed(1)
    cell = random_cell(gen, F=6, h=0.3, coupling=1.0)
    S = torch.tensor([[[0, 1, 0], [0.5, 0, 0], [0, 0, 0]]], dtype=torch.float64)  # sums 1, .5, 0
    f = torch.full((1, 3, 6), 0.7, dtype=torch.float64)
    x = torch.rand(1, 3, 6, generator=gen, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        for _ in range(400):
            x = cell.ode_step(x, S, f)
    assert spread(x, [0, 1, 2]) > 1e-4


def _connected_rows(pos: torch.Tensor, radius: float) -> torch.Tensor:
    """D^-1 A of the disk graph plus an edge to each agent's nearest neighbour (no zero row)."""
    d = torch.cdist(pos, pos)
    n = pos.shape[1]
    eye = torch.eye(n, dtype=torch.bool)
    A = (d <= radius) & ~eye
    nearest = d.masked_fill(eye, float("inf")).argmin(-1)
    A[0, torch.arange(n), nearest[0]] = True
    A = A | A.transpose(1, 2)
    A = A.double()
    return A / A.sum(-1, keepdim=True)


@pytest.mark.parametrize("encoder", ["paper", "relative"])
def test_net_single_consumer_team_reaches_consensus_on_switching_graphs(encoder: str) -> None:
    """Full network with M = 1: every agent selects the same consumer (same f) and every row of
    S sums to 1, so the whole team is one cluster, whatever the (switching) topology."""
    gen = torch.Generator().manual_seed(2)
    N = 9
    cfg = ModelConfig(
        state_dim=16, feat_dim=16, hidden=(32,), unfolds=2, ode_step=0.3, encoder=encoder
    )
    net = net64(cfg, seed=3)
    x = torch.rand(1, N, 16, generator=gen, dtype=torch.float64) * 2 - 1
    obs = random_obs(1, N, 1, gen=gen)
    s0 = spread(x, list(range(N)))
    with torch.no_grad():
        for _ in range(300):
            pos = torch.rand(1, N, 2, generator=gen, dtype=torch.float64) * 2 - 1
            o = replace(obs, agent_pos=pos, S=_connected_rows(pos, 0.6))
            _, x, aux = net(o, x)
            assert (aux.selected == 0).all()
    assert s0 > 0.5
    assert spread(x, list(range(N))) < 1e-3
