"""``ModelConfig.consumer_topk`` (issue 22): each agent's pair features, attention, gate and
attended readout on its k nearest consumers only, Xi and the selection scattered back to the
global consumer indices."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from lgtc_testkit import random_obs, randomize_

from lgtc.algos.losses import attention_imitation
from lgtc.configio import from_dict, to_dict
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.eval.policy import load_networks
from lgtc.models import LGTCNet, ModelConfig
from lgtc.models.critics import SoftQNet
from lgtc.models.relative import gather_consumers, nearest_consumers

CKPT = "docs/results/checkpoints/lgtc-ippo-guided-s2"
TOL = {"rtol": 1e-10, "atol": 1e-12}  # float64, the same sums in another order


def _pair(cfg: ModelConfig, k: int | None, head: str = "policy", seed: int = 1):
    """The full network and its top-k twin with the same (randomized) parameters."""
    torch.manual_seed(0)
    full = LGTCNet(cfg, head).double()
    randomize_(full, torch.Generator().manual_seed(seed), 0.3)
    top = LGTCNet(replace(cfg, consumer_topk=k), head).double()
    top.load_state_dict(full.state_dict())
    return full, top


def _outputs(out):
    return (out,) if isinstance(out, torch.Tensor) else (out.mean, out.log_std)


def _coverage(obs, gen):
    dem0 = obs.consumer_demand + torch.rand(obs.consumer_demand.shape, generator=gen).double()
    sup = torch.rand(obs.consumer_demand.shape, generator=gen).double()
    return replace(obs, consumer_demand0=dem0, consumer_supply=sup)


CASES = [
    ("lgtc", "argmax", False),
    ("lgtc", "soft", False),
    ("ippo", "argmax", False),
    ("lgtc", "argmax", True),
]


@pytest.mark.parametrize(("variant", "gate", "coverage"), CASES)
@pytest.mark.parametrize("head", ["policy", "value", "vector_value"])
def test_a_view_of_every_consumer_is_the_full_network(variant, gate, coverage, head) -> None:
    """k >= M: each agent's view is the M consumers nearest first, a permutation, and the
    attention is equivariant to it: the same outputs, state, Xi and selection."""
    g = torch.Generator().manual_seed(3)
    obs = random_obs(2, 12, 5, gen=g)
    obs = _coverage(obs, g) if coverage else obs
    cfg = ModelConfig(variant=variant, gate=gate, coverage_features=coverage)
    full, top = _pair(cfg, 9, head)
    x = 0.5 * torch.rand(2, 12, cfg.state_features, generator=g, dtype=torch.float64)
    a, xa, aux_a = full(obs, x)
    b, xb, aux_b = top(obs, x)
    for u, v in zip(_outputs(a), _outputs(b), strict=True):
        torch.testing.assert_close(v, u, **TOL)
    torch.testing.assert_close(xb, xa, **TOL)
    torch.testing.assert_close(aux_b.xi, aux_a.xi, **TOL)
    assert torch.equal(aux_b.selected, aux_a.selected)
    # the stored-sequence replay too (T = 3 steps, a reset at t = 1)
    seq = obs.map(lambda v: torch.stack([v, v.flip(-1) if v.dim() > 2 else v, v]))
    reset = torch.tensor([[False, False], [True, False], [False, False]])
    sa, _, qa = full.forward_sequence(seq, x, reset)
    sb, _, qb = top.forward_sequence(seq, x, reset)
    for u, v in zip(_outputs(sa), _outputs(sb), strict=True):
        torch.testing.assert_close(v, u, **TOL)
    torch.testing.assert_close(qb.xi, qa.xi, **TOL)


def test_soft_q_critic_with_every_consumer_in_view() -> None:
    g = torch.Generator().manual_seed(4)
    obs = random_obs(2, 8, 4, gen=g)
    torch.manual_seed(0)
    full = SoftQNet(ModelConfig()).double()
    randomize_(full, torch.Generator().manual_seed(2), 0.3)
    top = SoftQNet(ModelConfig(consumer_topk=4)).double()
    top.load_state_dict(full.state_dict())
    act = torch.rand(2, 8, 2, generator=g, dtype=torch.float64) - 0.5
    torch.testing.assert_close(top(obs, act), full(obs, act), **TOL)


@pytest.mark.parametrize("variant", ["lgtc", "ippo"])
def test_xi_is_a_distribution_on_the_k_nearest(variant) -> None:
    g = torch.Generator().manual_seed(5)
    B, N, M, k = 2, 30, 11, 3
    obs = random_obs(B, N, M, gen=g)
    _, net = _pair(ModelConfig(variant=variant), k)
    _, _, aux = net(obs)
    d = torch.cdist(obs.agent_pos, obs.consumer_pos)  # [B, N, M], an independent reference
    near = d.argsort(-1)[..., :k]
    in_view = torch.zeros(B, N, M, dtype=torch.bool).scatter(-1, near, True)
    assert aux.xi.shape == (B, N, M)
    torch.testing.assert_close(aux.xi.sum(-1), torch.ones(B, N, dtype=torch.float64))
    assert (aux.xi[~in_view] == 0).all() and (aux.xi[in_view] > 0).all()
    assert in_view.gather(-1, aux.selected.unsqueeze(-1)).all()  # a consumer of the view
    assert torch.equal(aux.selected, aux.xi.argmax(-1)) or net.cfg.has_state
    view = nearest_consumers(obs.agent_pos, obs.consumer_pos, k)
    assert torch.equal(view.sort(-1).values, near.sort(-1).values)
    assert nearest_consumers(obs.agent_pos, obs.consumer_pos, 50).shape == (B, N, M)


def test_pair_features_of_the_view_are_the_full_ones() -> None:
    g = torch.Generator().manual_seed(6)
    obs = random_obs(2, 10, 7, gen=g)
    full, top = _pair(ModelConfig(), 3)
    ef, et = full.encode(obs), top.encode(obs)
    assert et.pair.shape == (2, 10, 3, full.cfg.feat_dim)
    for a, b in ((ef.pair, et.pair), (ef.rel, et.rel), (ef.bias.unsqueeze(-1), et.bias)):
        ref = a.gather(2, et.view.unsqueeze(-1).expand(-1, -1, -1, a.shape[-1]))
        torch.testing.assert_close(b, ref.squeeze(-1) if b.dim() == 3 else ref, **TOL)
    radius = gather_consumers(obs.consumer_radius, et.view)  # [B, N, k]
    assert torch.equal(
        radius, obs.consumer_radius.unsqueeze(1).expand(-1, 10, -1).gather(2, et.view)
    )
    torch.testing.assert_close(et.delta, ef.delta, **TOL)  # Delta pools every consumer
    torch.testing.assert_close(et.phi, ef.phi, **TOL)


def test_gradients_flow_through_the_view() -> None:
    g = torch.Generator().manual_seed(7)
    obs = random_obs(2, 16, 9, gen=g)
    _, net = _pair(ModelConfig(gate="soft"), 3)
    x = 0.5 * torch.rand(2, 16, net.cfg.state_dim, generator=g, dtype=torch.float64)
    out, _, aux = net(obs, x)
    target = aux.selected.detach().roll(1, dims=-1)  # some targets off the view
    il, _ = attention_imitation(aux.xi, target)
    (out.mean.square().sum() + il).backward()
    for name in ("pair_enc.pair_in.weight", "pair_enc.consumer_in.weight", "prior.weight",
                 "cell.gate.weight", "cell.A0", "consumer_enc.kind_emb"):  # fmt: skip
        grad = net.get_parameter(name).grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name


def test_validation_and_the_checkpoint_without_the_field() -> None:
    for bad in (0, -2, 2.0, True, "8"):
        with pytest.raises(ValueError, match=r"ModelConfig\.consumer_topk.*None or an integer"):
            ModelConfig(consumer_topk=bad)
    with pytest.raises(ValueError, match=r"consumer_topk.*encoder='relative'"):
        ModelConfig(encoder="paper", consumer_topk=4)
    cfg = ModelConfig(consumer_topk=8)
    assert from_dict(ModelConfig, to_dict(cfg)) == cfg
    nets = load_networks(CKPT)  # a trained checkpoint from before the field
    assert nets.cfg.model_config.consumer_topk is None
    top = LGTCNet(replace(nets.cfg.model_config, consumer_topk=4), "policy")
    top.load_state_dict(nets.policy.state_dict())  # the same parameters: strict load
    env = ResourceEnv(replace(EnvConfig(), n_agents=12, n_consumers=6), seed=0)
    with torch.no_grad():
        out, _, aux = top(env.observe())
    assert torch.isfinite(out.mean).all() and ((aux.xi > 0).sum(-1) <= 4).all()
