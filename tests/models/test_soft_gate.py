"""``ModelConfig.gate = "soft"``: the attention-weighted gate of Eq. 6 (issue 21.3).

The paper's argmax gate passes an agent's input to its state only when the selection flips
(docs/design.md, "Does the cluster consensus carry information?"); the soft gate must move
the state continuously with the input, pass a gradient to it, and keep Theorem 1's box.
"""

from __future__ import annotations

import pytest
import torch
from lgtc_testkit import net64, random_obs, randomize_, replace

from lgtc.models import LGTCCell, ModelConfig


def _cell(gate: str, gen: torch.Generator) -> LGTCCell:
    cell = LGTCCell(8, 6, 0.5, 1, gate=gate).double()
    randomize_(cell, gen)
    return cell


def test_soft_gate_is_the_attention_weighted_mix_of_the_rows() -> None:
    gen = torch.Generator().manual_seed(0)
    cell = _cell("soft", gen)
    B, N, M = 2, 5, 3
    logits = torch.randn(B, N, M, generator=gen, dtype=torch.float64)
    table = torch.relu(torch.randn(B, M, 6, generator=gen, dtype=torch.float64))
    f, sel, xi = cell.select(logits, table)
    assert xi is not None
    expect = (torch.softmax(logits, -1).unsqueeze(-1) * table.unsqueeze(1)).sum(2)
    torch.testing.assert_close(f, expect, rtol=0, atol=1e-12)
    assert torch.equal(sel, logits.argmax(-1))
    assert (f >= 0).all()
    hard, _, none = _cell("argmax", gen).select(logits, table)
    assert none is None
    torch.testing.assert_close(hard, table[torch.arange(B)[:, None], sel])


def test_soft_gate_moves_the_state_with_the_input_and_passes_a_gradient() -> None:
    gen = torch.Generator().manual_seed(1)
    B, N, M, G = 1, 4, 3, 8
    x = torch.rand(B, N, 6, generator=gen, dtype=torch.float64) * 2 - 1
    S = torch.full((B, N, N), 1.0 / (N - 1), dtype=torch.float64) * (1 - torch.eye(N))
    phi = torch.randn(B, M, G, generator=gen, dtype=torch.float64)
    delta = torch.randn(B, N, G, generator=gen, dtype=torch.float64)
    bump = torch.zeros_like(delta)
    bump[0, 0] = 1e-3 * torch.randn(G, generator=gen, dtype=torch.float64)
    for gate in ("argmax", "soft"):
        cell = _cell(gate, torch.Generator().manual_seed(2))
        x0 = cell(x, S, delta, phi).x
        x1 = cell(x, S, delta + bump, phi).x
        d = delta.clone().requires_grad_(True)
        out = cell(x, S, d, phi).x.sum()
        if gate == "soft":  # a small change of agent 0's input moves agent 0's state
            out.backward()
            assert d.grad is not None
            assert (x1[0, 0] - x0[0, 0]).abs().max() > 1e-9
            assert d.grad[0, 0].abs().max() > 1e-6
        else:  # the same change flips no selection: the state is bit-identical, no gradient
            assert torch.equal(x1[0, 0], x0[0, 0])
            assert (
                not out.requires_grad or torch.autograd.grad(out, d, allow_unused=True)[0] is None
            )


@pytest.mark.parametrize("encoder", ["paper", "relative"])
def test_soft_gate_net_state_stays_in_unit_box(encoder: str) -> None:
    gen = torch.Generator().manual_seed(4)
    cfg = ModelConfig(state_dim=16, feat_dim=16, hidden=(32,), unfolds=2, encoder=encoder)
    net = net64(ModelConfig(**{**cfg.__dict__, "gate": "soft"}))
    randomize_(net, gen, scale=1.5)
    x = torch.rand(3, 8, 16, generator=gen, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        for _ in range(20):
            obs = random_obs(3, 8, 3, gen=gen, radius=0.9)
            _, x, _ = net(obs, x)
            assert x.abs().max() <= 1.0


def test_soft_gate_net_state_reacts_to_one_agents_supply() -> None:
    """The network-level version of the consensus probe: a change of agent 0's supply that
    flips no selection still changes agent 0's state (soft), or leaves it bit-identical
    (argmax, where no flip happens)."""
    gen = torch.Generator().manual_seed(5)
    obs = random_obs(1, 5, 3, gen=gen)
    sup = obs.agent_supply.clone()
    sup[0, 0] = sup[0, 0] + 1e-4
    changed = replace(obs, agent_supply=sup)
    moved = {}
    for gate in ("argmax", "soft"):
        net = net64(ModelConfig(state_dim=16, feat_dim=16, hidden=(32,), gate=gate), seed=7)
        x = torch.zeros(1, 5, 16, dtype=torch.float64)
        with torch.no_grad():
            _, xa, _ = net(obs, x)
            _, xb, _ = net(changed, x)
        moved[gate] = (xa[0, 0] - xb[0, 0]).abs().max().item()
    assert moved["soft"] > 0
    assert moved["argmax"] == 0


def test_gate_is_validated() -> None:
    with pytest.raises(ValueError, match="gate"):
        ModelConfig(gate="hard")
    with pytest.raises(ValueError, match="gate"):
        LGTCCell(4, 4, 0.5, 1, gate="hard")
