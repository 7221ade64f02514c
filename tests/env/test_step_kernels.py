"""The env step's CPU kernels (``lgtc.env._kernels``, issue 22) and read-outs against the torch
rules they replace, bit for bit: ``pairwise_dist`` (torch's norm), ``adjacency``'s k nearest
(the dense ``topk`` rule, ties at the ``k``-th distance to the lower index), ``ClosePairs``,
``consumer_index`` (masked ``argmin``) and the 'sparse' ``completions``; on lattices and
stacked agents (exact ties), with inactive agents, NaN positions and both float dtypes."""

from __future__ import annotations

import pytest
import torch

from lgtc.env.graph import adjacency, pairwise_dist


def _dense_rule(pos, radius, active, k):
    """The dense rule as ``adjacency`` computes it without the kernel (its ``topk`` form)."""
    d = pairwise_dist(pos, pos)
    N = pos.shape[1]
    eye = torch.eye(N, dtype=torch.bool)
    adj = (d <= radius) & active.unsqueeze(2) & active.unsqueeze(1) & ~eye
    far = d.masked_fill(~adj, float("inf"))
    kth = far.topk(k, dim=-1, largest=False, sorted=False).values.amax(-1, keepdim=True)
    less, tie = far < kth, adj & (far == kth)
    near = adj & (less | (tie & (tie.cumsum(-1) <= k - less.sum(-1, keepdim=True))))
    return near.to(pos.dtype)


def _positions(B, N, layout, dtype, g):
    pos = torch.rand(B, N, 2, generator=g, dtype=dtype) * 2 - 1
    if layout == "lattice":  # many exactly equal distances
        pos = (pos / 0.1).round() * 0.1
    elif layout == "stacked":  # groups of agents on the same point (distance 0 ties)
        pos = pos[:, torch.randint(0, max(1, N // 8), (N,), generator=g)]
    return pos


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", ["uniform", "lattice", "stacked"])
def test_kernel_is_the_dense_rule(layout, dtype) -> None:
    g = torch.Generator().manual_seed(7)
    for N in (3, 17, 120, 400):
        pos = _positions(2, N, layout, dtype, g)
        active = torch.rand(2, N, generator=g) > 0.15
        active[1, : N // 2] = False  # a batch row with half the team out
        for radius in (0.2, 0.3, 1.0, 4.0):  # 0.2 and 0.3: lattice distances
            for k in (1, 2, 5, 16, 40):
                if k >= N - 1:
                    continue
                got = adjacency(pos, radius, active, max_neighbors=k)
                want = _dense_rule(pos, radius, active, k)
                assert got.dtype == want.dtype
                assert torch.equal(got, want), (N, radius, k)


def test_kernel_at_scale_with_the_step_distances() -> None:
    """N = 1000 (issue 22's size), passing the distances as ``ResourceEnv.step`` does."""
    g = torch.Generator().manual_seed(3)
    pos = torch.rand(1, 1000, 2, generator=g) * 2 - 1
    active = torch.rand(1, 1000, generator=g) > 0.05
    d = pairwise_dist(pos, pos)
    got = adjacency(pos, 1.0, active, dist=d, max_neighbors=16)
    assert torch.equal(got, _dense_rule(pos, 1.0, active, 16))
    assert int(got.sum(-1).max()) == 16


def test_inactive_broadcast_and_nan() -> None:
    """``active`` broadcast over the batch; an agent at a NaN position has no neighbours and
    is no one's (``d <= radius`` is False), as in the dense rule."""
    g = torch.Generator().manual_seed(5)
    pos = torch.rand(3, 50, 2, generator=g) * 2 - 1
    pos[1, 4] = float("nan")
    active = (torch.rand(1, 50, generator=g) > 0.2).expand(3, -1)
    got = adjacency(pos, 0.5, active, max_neighbors=6)
    assert torch.equal(got, _dense_rule(pos, 0.5, active, 6))
    assert float(got[1, 4].sum()) == 0.0 and float(got[1, :, 4].sum()) == 0.0


def _close_pairs_rule(pair_dist, active, eps):
    """``ClosePairs.of`` as computed without the kernel (``nonzero``, then the filter)."""
    b, i, j = (pair_dist < eps).nonzero(as_tuple=True)
    keep = (i != j) & active[b, i] & active[b, j]
    b, i, j = b[keep], i[keep], j[keep]
    return b, i, j, pair_dist[b, i, j]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", ["uniform", "lattice", "stacked"])
def test_close_pairs_kernel_is_the_nonzero_rule(layout, dtype) -> None:
    from lgtc.env.rewards import ClosePairs

    g = torch.Generator().manual_seed(11)
    for N in (2, 30, 300):
        pos = _positions(2, N, layout, dtype, g)
        active = torch.rand(2, N, generator=g) > 0.2
        d = pairwise_dist(pos, pos)
        for eps in (0.1, 0.2, 0.35):  # 0.1 and 0.2: lattice distances
            got = ClosePairs.of(d, active, eps)
            for x, y in zip(got, _close_pairs_rule(d, active, eps), strict=True):
                assert x.dtype == y.dtype and torch.equal(x, y), (N, eps)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("n", [2, 3])
def test_pair_dist_kernel_is_torch_norm(n, dtype) -> None:
    """``pairwise_dist`` (the kernel where ``_kernel_is_norm`` holds) against torch's norm of
    the differences, bit for bit: many shapes (the training batch's and issue 22's), lattice,
    tiny and stacked coordinates, a non-contiguous input (torch's norm then reduces the
    differences in another layout, with other roundings: the kernel is not taken)."""
    from lgtc.env.graph import _norm_of_differences

    g = torch.Generator().manual_seed(13)
    shapes = [(1, 1, 1), (1, 2, 3), (1024, 10, 4), (64, 10, 10), (3, 33, 17), (2, 257, 259)]
    for B, P, Q in [*shapes, (1, 1000, 1000), (1, 1000, 250)]:
        a = torch.rand(B, P, n, generator=g, dtype=dtype) * 2 - 1
        b = torch.rand(B, Q, n, generator=g, dtype=dtype) * 2 - 1
        for x, y in ((a, b), ((a / 0.1).round() * 0.1, (b * 1e3).round() / 1e3), (a * 1e-20, b)):
            assert torch.equal(pairwise_dist(x, y), _norm_of_differences(x, y)), (B, P, Q)
        stacked = a[:, torch.randint(0, P, (P,), generator=g)]
        assert torch.equal(pairwise_dist(stacked, stacked), _norm_of_differences(stacked, stacked))
    a = torch.rand(2, n, 40, generator=g, dtype=dtype).transpose(1, 2)  # not contiguous
    assert torch.equal(pairwise_dist(a, a), _norm_of_differences(a, a))


def test_pair_dist_keeps_torch_where_the_kernel_does_not_apply() -> None:
    """Autograd, a broadcast batch and 4 coordinates take torch's norm (same values)."""
    from lgtc.env.graph import _norm_of_differences

    g = torch.Generator().manual_seed(17)
    a = (torch.rand(2, 9, 2, generator=g) * 2 - 1).requires_grad_()
    pairwise_dist(a, torch.zeros(2, 3, 2)).sum().backward()
    assert a.grad is not None and torch.isfinite(a.grad).all()
    b = torch.rand(1, 5, 2, generator=g)
    assert pairwise_dist(a.detach(), b).shape == (2, 9, 5)
    c = torch.rand(2, 9, 4, generator=g)
    assert torch.equal(pairwise_dist(c, c), _norm_of_differences(c, c))


def _consumer_index_rule(dist, radius, active):
    """``delivery.consumer_index`` as computed without the kernel (masked ``argmin``)."""
    inside = dist <= radius.unsqueeze(1)
    nearest = dist.masked_fill(~inside, float("inf")).argmin(dim=-1)
    at = inside.gather(-1, nearest.unsqueeze(-1)).squeeze(-1) & active
    return torch.where(at, nearest, -1)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("layout", ["uniform", "lattice", "stacked"])
def test_consumer_index_kernel_is_the_argmin_rule(layout, dtype) -> None:
    """Overlapping areas, equal distances to two consumers (lattice), radii on lattice
    distances, inactive agents and a NaN position."""
    from lgtc.env.delivery import consumer_index

    g = torch.Generator().manual_seed(19)
    for N, M in ((1, 1), (40, 9), (500, 120)):
        pos = _positions(2, N, layout, dtype, g)
        cons = _positions(2, M, "lattice" if layout == "lattice" else "uniform", dtype, g)
        pos[1, 0] = float("nan")
        for r in (0.1, 0.2, 0.45):
            radius = torch.full((2, M), r, dtype=dtype)
            radius[:, ::3] = 2 * r  # overlapping areas of two sizes
            active = torch.rand(2, N, generator=g) > 0.2
            dist = pairwise_dist(pos, cons)
            got = consumer_index(dist, radius, active)
            assert torch.equal(got, _consumer_index_rule(dist, radius, active)), (N, M, r)


def test_sparse_completions_count_the_dense_sum() -> None:
    """``Transition.completions`` in the 'sparse' step (read at the completed demands) is the
    dense ``(contributed & completed).sum((2, 3))``."""
    from dataclasses import replace

    from lgtc.env.rewards import Transition

    g = torch.Generator().manual_seed(23)
    B, N, M, K = 3, 50, 12, 3
    z = torch.zeros(B, N, 2)
    tr = Transition(
        pos_prev=z, pos=z, overshoot=z[..., 0], outstanding_prev=torch.zeros(B, M, K),
        outstanding=torch.zeros(B, M, K), demand0=torch.ones(B, M, K),
        required=torch.ones(B, M, dtype=torch.bool), at=torch.full((B, N), -1),
        released_inst=torch.zeros(B, N, K), delivered_pers=torch.zeros(B, N, K),
        delivered_pers_prev=z[..., 0], completed=torch.rand(B, M, K, generator=g) > 0.7,
        contributed=torch.rand(B, N, M, K, generator=g) > 0.5, target_pos=z,
        target_radius=z[..., 0], has_target=torch.ones(B, N, dtype=torch.bool),
        pair_dist=torch.zeros(B, N, N), active=torch.ones(B, N, dtype=torch.bool),
    )  # fmt: skip
    want = (tr.contributed & tr.completed.unsqueeze(1)).sum(dim=(2, 3))
    assert tr.consumer is not None and int(want.sum()) > 0
    assert torch.equal(tr.completions(), want)
    none = replace(tr, completed=torch.zeros(B, M, K, dtype=torch.bool))
    assert torch.equal(none.completions(), torch.zeros(B, N, dtype=torch.long))


def test_no_neighbour_cap_of_zero_reaches_the_kernel() -> None:
    """``max_neighbors = 0`` (which ``EnvConfig`` refuses) keeps the dense rule's error."""
    pos = torch.rand(1, 20, 2)
    with pytest.raises(IndexError):  # torch's topk / amax of no value
        adjacency(pos, 1.0, torch.ones(1, 20, dtype=torch.bool), max_neighbors=0)
