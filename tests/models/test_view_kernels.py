"""The policy tick's CPU kernels (``lgtc.models._kernels``, issue 22) against the torch rules
they replace, bit for bit: ``graph.support_view`` (``mask_support`` then ``graph_view``: the
masked support and its neighbour lists) and ``relative.nearest_consumers`` (``topk`` of the
squared distances, with torch's own order on ties); on lattices and stacked points (exact
ties), with disabled and isolated agents, NaN / infinite values, both float dtypes and B > 1;
the fallbacks; and whole networks (``LGTCNet``, ``NetPolicy``) with and without the kernels."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.env.graph import support_matrix
from lgtc.models import _kernels, graph, relative
from lgtc.models.graph import Neighbors, graph_view, mask_support, support_view
from lgtc.models.relative import _nearest_kernel, _nearest_topk, nearest_consumers

DTYPES = [torch.float32, torch.float64]
LAYOUTS = ["uniform", "lattice", "stacked"]


def _bits(t: torch.Tensor) -> torch.Tensor:
    """``t`` as integers of its width (floats compared bit for bit: NaN, -0.0 included)."""
    if t.dtype == torch.float32:
        return t.view(torch.int32)
    return t.view(torch.int64) if t.dtype == torch.float64 else t


def _same(x: torch.Tensor, y: torch.Tensor) -> bool:
    """Same dtype, shape, strides and bits."""
    return (
        x.dtype == y.dtype
        and x.shape == y.shape
        and x.stride() == y.stride()
        and torch.equal(_bits(x), _bits(y))
    )


def _same_view(got, want) -> bool:
    """``support_view``'s pair against ``(mask_support, graph_view)``'s, bit for bit; a dense
    view must be the masked support itself, as ``graph_view`` returns it."""
    (gm, gv), (wm, wv) = got, want
    if not _same(gm, wm) or isinstance(gv, Neighbors) != isinstance(wv, Neighbors):
        return False
    if not isinstance(wv, Neighbors):
        return gv is gm
    return all(_same(a, b) for a, b in zip(gv, wv, strict=True))


def _positions(B: int, N: int, layout: str, dtype: torch.dtype, g, n: int = 2) -> torch.Tensor:
    pos = torch.rand(B, N, n, generator=g, dtype=dtype) * 2 - 1
    if layout == "lattice":  # many exactly equal distances
        pos = (pos / 0.1).round() * 0.1
    elif layout == "stacked":  # groups of points at the same place (distance-0 ties)
        pos = pos[:, torch.randint(0, max(1, N // 8), (N,), generator=g)]
    return pos


def _torch_view(S: torch.Tensor, active: torch.Tensor, mode: str):
    masked = mask_support(S, active)
    return masked, graph_view(masked, mode)


# ----- support_view -----------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("layout", LAYOUTS)
def test_support_view_is_mask_then_graph_view(layout, dtype) -> None:
    """The env's supports (k-nearest caps and radius graphs: isolated agents, sparse and dense
    rows), with disabled agents the env's S still links (the mask does the work), B = 3, every
    mode, on both sides of ``SPARSE_MIN_AGENTS`` and of the 'auto' fill limit."""
    g = torch.Generator().manual_seed(1)
    for N in (20, 255, 256, 400):
        pos = _positions(3, N, layout, dtype, g)
        env_active = torch.rand(3, N, generator=g) > 0.1
        active = env_active & (torch.rand(3, N, generator=g) > 0.1)
        active[2] = False  # a batch row with the whole team out
        for radius, cap in ((0.15, None), (0.3, 8), (1.0, 16), (1.0, None)):
            S = support_matrix(pos, radius, env_active, max_neighbors=cap)
            for mode in ("auto", "sparse", "dense"):
                got = support_view(S, active, mode)
                assert _same_view(got, _torch_view(S, active, mode)), (N, radius, cap, mode)


@pytest.mark.parametrize("dtype", DTYPES)
def test_support_view_special_values(dtype) -> None:
    """NaN and infinite entries (NaN or inf times a disabled agent's 0 is NaN: still a
    non-zero, listed), negative values and -0.0 (-x * 0 is -0.0: not listed), an active mask
    of S's own float dtype, and an empty row for every agent (k = 1 of padding)."""
    g = torch.Generator().manual_seed(2)
    B, N = 2, 300
    S = torch.rand(B, N, N, generator=g, dtype=dtype)
    S = S * (torch.rand(B, N, N, generator=g) < 0.02)
    S[0, 3, 7], S[0, 4, 5], S[1, 9, 0] = float("nan"), float("inf"), float("-inf")
    S[1, 10, 11], S[1, 12, 13] = -0.5, -0.0
    active = torch.rand(B, N, generator=g) > 0.2
    active[0, 3], active[0, 5], active[1, 0], active[1, 11] = False, False, False, False
    for mode in ("auto", "sparse"):
        got = support_view(S, active, mode)
        assert _same_view(got, _torch_view(S, active, mode)), mode
        assert torch.isnan(got[0][0, 3, 7]) and torch.isnan(got[0][0, 4, 5])
        af = active.to(dtype)
        assert _same_view(support_view(S, af, mode), _torch_view(S, af, mode))
    empty = torch.zeros(B, N, N, dtype=dtype)
    got = support_view(empty, active, "sparse")
    assert _same_view(got, _torch_view(empty, active, "sparse")) and got[1].idx.shape[-1] == 1


def test_support_view_keeps_torch_where_the_kernels_do_not_apply() -> None:
    """Autograd, a non-contiguous S and a broadcast ``active`` take the torch functions (the
    same results); an unknown mode is refused as ``graph_view`` refuses it."""
    g = torch.Generator().manual_seed(3)
    pos = torch.rand(2, 300, 2, generator=g, dtype=torch.float64) * 2 - 1
    active = torch.rand(2, 300, generator=g) > 0.1
    S = support_matrix(pos, 0.2, active)
    assert not graph._view_kernel_applies(S.requires_grad_(), active, "sparse")
    masked, nb = support_view(S, active, "sparse")
    nb.w.sum().backward()
    assert S.grad is not None and masked.requires_grad
    St = S.detach().transpose(1, 2)
    assert _same_view(support_view(St, active, "sparse"), _torch_view(St, active, "sparse"))
    one = active[:1]
    assert _same_view(support_view(S.detach(), one, "auto"), _torch_view(S.detach(), one, "auto"))
    with pytest.raises(ValueError, match=r"auto.*dense.*sparse"):
        support_view(S.detach(), active, "csr")


def test_support_view_at_scale() -> None:
    """Issue 22's size: N = 1000 with a 16-neighbour cap and 5% of the team disabled."""
    g = torch.Generator().manual_seed(4)
    pos = torch.rand(1, 1000, 2, generator=g) * 2 - 1
    active = torch.rand(1, 1000, generator=g) > 0.05
    S = support_matrix(pos, 1.0, torch.ones(1, 1000, dtype=torch.bool), max_neighbors=16)
    got = support_view(S, active, "auto")
    assert isinstance(got[1], Neighbors) and got[1].idx.shape[-1] == 16
    assert _same_view(got, _torch_view(S, active, "auto"))


# ----- nearest_consumers ------------------------------------------------------------------------


def _d2(p: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    return (c.unsqueeze(1) - p.unsqueeze(2)).square().sum(-1)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("layout", LAYOUTS)
def test_nearest_kernel_is_topk(layout, dtype, n) -> None:
    """Indices equal to ``topk``'s (and the kernel's distances to torch's, bit for bit) for k
    on both of torch's sorts (``k * 64 <= M``: partial sort; above: nth_element), k = M and
    k > M, at B = 2; lattices and stacked points hold many ties (rows the kernel hands to
    ``topk``)."""
    g = torch.Generator().manual_seed(5)
    for N, M in ((1, 1), (7, 3), (60, 130), (300, 600)):
        p = _positions(2, N, layout, dtype, g, n)
        c = _positions(2, M, layout, dtype, g, n)
        for k in (1, 2, 8, 16, M, M + 3):
            got = nearest_consumers(p, c, k)
            assert _same(got, _nearest_topk(p, c, k)), (N, M, k)
        _, d2 = _nearest_kernel(p, c, min(8, M))
        assert _same(d2, _d2(p, c))


@pytest.mark.parametrize("dtype", DTYPES)
def test_ties_and_non_finite_rows_are_flagged(dtype) -> None:
    """The kernel flags exactly the rows whose answer a tie could change (there ``topk`` is
    taken), and those rows exist in the probes above: a lattice's equal distances, a repeated
    consumer, NaN and infinite positions."""
    g = torch.Generator().manual_seed(6)
    p = _positions(1, 200, "lattice", dtype, g)
    c = torch.cat([_positions(1, 99, "lattice", dtype, g), torch.zeros(1, 1, 2, dtype=dtype)], 1)
    c[0, 5] = c[0, 4]
    p[0, 0], p[0, 1], c[0, 7] = float("nan"), float("inf"), float("nan")
    d2 = torch.empty(1, 200, 100, dtype=dtype)
    idx = torch.empty(1, 200, 8, dtype=torch.long)
    tied = torch.empty(1, 200, dtype=torch.bool)
    _kernels.nearest_view(p.numpy(), c.numpy(), 8, d2.numpy(), idx.numpy(), tied.numpy())
    inf = float("inf")
    vals = _d2(p, c).sort(dim=-1, stable=True).values.nan_to_num(nan=inf, posinf=inf)
    kth = vals[..., 7:8]
    want = (vals[..., 1:8] == vals[..., :7]).any(-1) | (vals[..., 8] == kth[..., 0])
    want |= ~torch.isfinite(kth[..., 0])
    assert torch.equal(tied, want) and 0 < int(tied.sum()) < 200
    assert bool(tied[0, 0]) and bool(tied[0, 1])
    assert _same(nearest_consumers(p, c, 8), _nearest_topk(p, c, 8))


def test_nearest_keeps_topk_where_the_kernel_does_not_apply() -> None:
    """Mixed dtypes, 4 coordinates, a non-contiguous input, a broadcast batch and k = 0 take
    ``topk`` (its results, its errors); autograd inputs take the kernel (indices only)."""
    g = torch.Generator().manual_seed(7)
    p = torch.rand(2, 50, 2, generator=g, dtype=torch.float64)
    c = torch.rand(2, 20, 2, generator=g, dtype=torch.float64)
    assert _same(nearest_consumers(p, c.float(), 4), _nearest_topk(p, c.float(), 4))
    p4, c4 = torch.rand(2, 50, 4, generator=g), torch.rand(2, 20, 4, generator=g)
    assert _same(nearest_consumers(p4, c4, 4), _nearest_topk(p4, c4, 4))
    pt = torch.rand(2, 2, 50, generator=g).transpose(1, 2)
    assert _same(nearest_consumers(pt, c.float(), 4), _nearest_topk(pt, c.float(), 4))
    assert _same(nearest_consumers(p, c[:1], 4), _nearest_topk(p, c[:1], 4))
    assert nearest_consumers(p, c, 0).shape == (2, 50, 0)
    assert relative._nearest_kernel_applies(p.requires_grad_(), c, 4)
    assert _same(nearest_consumers(p, c, 4), _nearest_topk(p.detach(), c, 4))


def test_a_failed_probe_keeps_topk(monkeypatch) -> None:
    """The probe fails where the kernel would give other indices (here: a kernel that drops
    its tie flags), and ``nearest_consumers`` then gives ``topk``'s."""
    real = _kernels.nearest_view

    def untied(p, c, k, d2, idx, tied) -> None:
        real(p, c, k, d2, idx, tied)
        tied[:] = False  # the kernel's own tie order everywhere: not torch's

    monkeypatch.setattr(_kernels, "nearest_view", untied)
    assert relative._view_is_topk.__wrapped__(torch.float32) is False
    monkeypatch.setattr(_kernels, "nearest_view", real)
    assert relative._view_is_topk.__wrapped__(torch.float32) is True
    calls = []
    monkeypatch.setattr(relative, "_view_is_topk", lambda dtype: calls.append(dtype) or False)
    monkeypatch.setattr(relative, "_nearest_kernel", None)  # must not be reached
    g = torch.Generator().manual_seed(8)
    p, c = (
        _positions(2, 80, "lattice", torch.float32, g),
        _positions(2, 30, "lattice", torch.float32, g),
    )
    assert _same(nearest_consumers(p, c, 8), _nearest_topk(p, c, 8)) and calls


def test_nearest_at_scale() -> None:
    """Issue 22's size: N = 1000 agents, M = 250 consumers, k = 8, float32."""
    g = torch.Generator().manual_seed(9)
    p, c = torch.rand(1, 1000, 2, generator=g) * 2 - 1, torch.rand(1, 250, 2, generator=g) * 2 - 1
    assert _same(nearest_consumers(p, c, 8), _nearest_topk(p, c, 8))


@pytest.mark.filterwarnings("ignore::torch.jit.TracerWarning")
@pytest.mark.filterwarnings("ignore:`torch.jit.trace` is deprecated:DeprecationWarning")
def test_traced_calls_record_the_torch_ops() -> None:
    """Under ``torch.jit.trace`` (what the ONNX export of ``lgtc.deploy`` runs) both keep the
    torch functions: the traced graph computes new inputs' views, not the traced input's
    (which a kernel's output would leave in it as a constant)."""
    g = torch.Generator().manual_seed(11)

    def views(S, active, p, c):
        return support_view(S, active, "sparse")[0], nearest_consumers(p, c, 4)

    def inputs():
        pos = torch.rand(1, 300, 2, generator=g) * 2 - 1
        active = torch.rand(1, 300, generator=g) > 0.1
        c = torch.rand(1, 40, 2, generator=g) * 2 - 1
        return support_matrix(pos, 0.2, active), active, pos, c

    traced = torch.jit.trace(views, inputs(), check_trace=False)
    new = inputs()
    for a, b in zip(traced(*new), views(*new), strict=True):
        assert _same(a, b)


# ----- whole networks ---------------------------------------------------------------------------


def _torch_rules(monkeypatch) -> None:
    """Every ``support_view`` / ``nearest_consumers`` call by the torch functions."""
    monkeypatch.setattr(graph, "_view_kernel_applies", lambda *a: False)
    monkeypatch.setattr(relative, "_nearest_kernel_applies", lambda *a: False)


def _scene(N: int = 300, B: int = 2, seed: int = 10):
    """An env at N = 300 (sparse graphs: a 6-neighbour cap), a tenth of the team disabled in
    the model's view, and a few steps of its observations."""
    from lgtc.env import EnvConfig, ResourceEnv

    cfg = EnvConfig(n_agents=N, n_consumers=N // 4, comm_max_neighbors=6, assign_solver="auto")
    env = ResourceEnv(cfg, batch_size=B, seed=seed)
    g = torch.Generator().manual_seed(seed)
    obs = [env.observe()]
    for _ in range(2):
        u = 0.3 * torch.randn(B, N, 2, generator=g).clamp(-1, 1)
        obs.append(env.step(u)[0])
    off = torch.rand(B, N, generator=g) < 0.1
    return [replace(o, active=o.active & ~off) for o in obs]


CONFIGS = [
    {"variant": "ippo", "consumer_topk": 8},
    {"variant": "lgtc", "consumer_topk": 4, "neighbor_scales": (0.1, 0.3)},
    {"variant": "lgtc", "consumer_topk": None, "gate": "soft"},
]


@pytest.mark.parametrize("kw", CONFIGS)
def test_network_outputs_and_gradients_with_and_without_kernels(kw, monkeypatch) -> None:
    """``forward`` (outputs, state, Aux) and a training step (``forward_sequence``, the
    regularizer's data-dependent rate through ``Aux.degree``, backward) are the same bit for
    bit with the kernels and with the torch rules, on sparse graphs (N = 300)."""
    from lgtc_testkit import randomize_

    from lgtc.models import LGTCNet, ModelConfig

    obs = _scene()
    seq = obs[0].stack(obs)
    torch.manual_seed(0)
    net = LGTCNet(ModelConfig(**kw))
    randomize_(net, torch.Generator().manual_seed(1), 0.3)
    assert isinstance(net.encode(obs[0]).graph, Neighbors)

    def run() -> list[torch.Tensor]:
        net.zero_grad(set_to_none=True)
        out, x, aux = net(obs[1])
        outs = [out.mean, out.log_std, x, *(t for t in aux if t is not None)]
        sout, _, saux = net.forward_sequence(seq)
        loss = sout.mean.square().mean() + net.regularizer(saux)
        loss.backward()
        return [*outs, sout.mean, loss, *(p.grad for p in net.parameters() if p.grad is not None)]

    with_kernels = run()
    _torch_rules(monkeypatch)
    with_torch = run()
    assert len(with_kernels) == len(with_torch)
    for a, b in zip(with_kernels, with_torch, strict=True):
        assert _same(a, b)


def test_policy_actions_with_and_without_kernels(monkeypatch) -> None:
    """The committed guided checkpoint's ``NetPolicy`` with a consumer view of 8 (issue 22's
    tick) on the env at N = 300: the same actions at every step of a short episode."""
    from lgtc.env import ResourceEnv
    from lgtc.eval.policy import NetPolicy, load_networks
    from lgtc.models import LGTCNet

    nets = load_networks("docs/results/checkpoints/lgtc-ippo-guided-s2")
    pols = []
    for _ in range(2):
        net = LGTCNet(replace(nets.policy.cfg, consumer_topk=8), "policy")
        net.load_state_dict(nets.policy.state_dict())
        pols.append(NetPolicy(net))
    cfg = replace(nets.cfg.env, n_agents=300, n_consumers=75, comm_max_neighbors=16)
    env = ResourceEnv(replace(cfg, assign_solver="auto"), batch_size=1, seed=0)
    obs = env.reset(seed=1)
    for _ in range(3):
        u = pols[0](env, obs)
        with monkeypatch.context() as m:
            _torch_rules(m)
            assert _same(u, pols[1](env, obs))
        obs = env.step(u)[0]
    assert isinstance(pols[0].net.encode(obs).graph, Neighbors)
