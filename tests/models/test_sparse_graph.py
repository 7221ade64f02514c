"""Dense and sparse (neighbour-list) evaluation of the graph products give the same results:
the graph filter, the neighbour encoder and the whole policy's actions (models.graph)."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.models import LGTCNet, ModelConfig
from lgtc.models.graph import (
    GraphFilter,
    Neighbors,
    graph_view,
    mask_support,
    neighbors_of,
    normalized_adjacency,
    propagate,
)
from lgtc.models.relative import NeighborEncoder

# float64 products summed in another order: equal to rounding (1e-12 relative)
TOL = {"rtol": 1e-10, "atol": 1e-12}


def _support(B: int, N: int, radius: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(B, N, 2, generator=g, dtype=torch.float64) * 2 - 1
    active = torch.rand(B, N, generator=g) > 0.15
    return pos, mask_support(normalized_adjacency(pos, radius, active), active)


def test_neighbor_lists_hold_exactly_the_nonzeros() -> None:
    _, S = _support(3, 40, 0.4, 0)
    nb = neighbors_of(S)
    k = int((S != 0).sum(-1).max())
    assert nb.idx.shape == (3, 40, k)
    dense = torch.zeros_like(S)
    b = torch.arange(3)[:, None, None].expand_as(nb.idx)
    i = torch.arange(40)[None, :, None].expand_as(nb.idx)
    dense.index_put_((b[nb.mask], i[nb.mask], nb.idx[nb.mask]), nb.w[nb.mask])
    assert torch.equal(dense, S)  # every non-zero once, nothing else
    assert (nb.w[~nb.mask] == 0).all() and torch.equal(nb.mask, nb.w != 0)
    row = nb.idx.masked_fill(~nb.mask, 10**6)
    assert (row[..., 1:] >= row[..., :-1]).all()  # increasing j within a row


@pytest.mark.parametrize(("N", "radius"), [(30, 0.3), (60, 1.0), (300, 0.2)])
def test_filter_and_neighbor_encoder_agree(N: int, radius: float) -> None:
    pos, S = _support(2, N, radius, N)
    nb = neighbors_of(S)
    X = torch.randn(2, N, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(propagate(nb, X), torch.bmm(S, X), **TOL)
    filt = GraphFilter(5, 7).double()
    torch.testing.assert_close(filt(nb, X), filt(S, X), **TOL)
    enc = NeighborEncoder(2, (0.1, 0.4)).double()
    torch.testing.assert_close(enc(pos, nb), enc(pos, S), **TOL)


def test_graph_view_modes() -> None:
    _, sparse = _support(1, 300, 0.1, 2)  # about 2% of N per row: lists
    _, dense = _support(1, 300, 1.0, 2)  # C = 1: a third of N per row or more: dense
    assert isinstance(graph_view(sparse, "auto"), Neighbors)
    assert graph_view(dense, "auto") is dense
    _, small = _support(1, 20, 0.1, 2)
    assert graph_view(small, "auto") is small  # below SPARSE_MIN_AGENTS
    assert isinstance(graph_view(small, "sparse"), Neighbors)
    assert graph_view(sparse, "dense") is sparse
    with pytest.raises(ValueError, match=r"auto.*dense.*sparse"):
        graph_view(small, "csr")


@pytest.mark.parametrize("comm_radius", [0.3, 1.0])
def test_policy_actions_agree(comm_radius: float) -> None:
    """The same network on the same environment observations: equal actions and state."""
    cfg = EnvConfig(n_agents=40, n_consumers=10, comm_radius=comm_radius)
    env = ResourceEnv(cfg, batch_size=2, dtype=torch.float64, seed=5)
    env.disable(3, torch.tensor([True, False]))
    torch.manual_seed(0)
    net = LGTCNet(ModelConfig()).double().eval()
    obs = env.observe()
    x = net.initial_state(2, 40, dtype=torch.float64)
    outs = {}
    for mode in ("dense", "sparse"):
        net.graph_mode = mode
        with torch.no_grad():
            out, x1, aux = net(obs, x)
            out2, x2, _ = net(obs, x1)
        outs[mode] = (out.mean, x1, aux.xi, out2.mean, x2)
    for a, b in zip(outs["dense"], outs["sparse"], strict=True):
        torch.testing.assert_close(a, b, **TOL)


@pytest.mark.parametrize("topk", [None, 3])
def test_sequence_replay_agrees(topk: int | None) -> None:
    """``forward_sequence`` (the cell's exchange on the lists of each step, issue 22) with and
    without a consumer view."""
    cfg = EnvConfig(n_agents=40, n_consumers=10, comm_radius=0.3)
    env = ResourceEnv(cfg, batch_size=2, dtype=torch.float64, seed=6)
    obs = [env.observe()]
    for _ in range(2):
        obs.append(env.step(0.5 * torch.randn(2, 40, 2, dtype=torch.float64).clamp(-0.7, 0.7))[0])
    seq = obs[0].stack(obs)
    torch.manual_seed(1)
    net = LGTCNet(ModelConfig(consumer_topk=topk)).double().eval()
    x0 = 0.3 * torch.rand(2, 40, net.cfg.state_dim, dtype=torch.float64)
    reset = torch.tensor([[False, False], [False, True], [False, False]])
    outs = {}
    for mode in ("dense", "sparse"):
        net.graph_mode = mode
        with torch.no_grad():
            out, x, aux = net.forward_sequence(seq, x0, reset)
        outs[mode] = (out.mean, x, aux.xi)
    for a, b in zip(outs["dense"], outs["sparse"], strict=True):
        torch.testing.assert_close(a, b, **TOL)
