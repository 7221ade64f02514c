"""ONNX export of one agent's tick (message + step graphs) and of the team tick: the per-agent
protocol assembled over a team equals the batched torch team tick (docs/deploy.md)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")

from lgtc.deploy.export import (
    OnnxAgent,
    OnnxTeam,
    assembled_tick,
    export_policy,
    load_manifest,
    parity,
    torch_agent_fns,
)
from lgtc.env import EnvConfig, Obs, ResourceEnv
from lgtc.models import LGTCNet, ModelConfig, normalized_adjacency

ENV = EnvConfig(n_agents=5, n_consumers=3, max_steps=16)
CONFIGS = {
    "lgtc-relative": ModelConfig(),
    "ippo-relative": ModelConfig(variant="ippo"),
    "lgtc-paper": ModelConfig(encoder="paper"),
    "ippo-paper": ModelConfig(encoder="paper", variant="ippo"),
    "lgtc-relative-U3": ModelConfig(unfolds=3),
    "lgtc-relative-top2": ModelConfig(consumer_topk=2),  # each agent sees 2 of the 3
    "ippo-relative-top2": ModelConfig(variant="ippo", consumer_topk=2, gate="soft"),
    # the recommended recipe's features: the consumers' coverage and presence broadcasts
    "ippo-presence": ModelConfig(variant="ippo", coverage_features=True, presence_features=True),
    "lgtc-presence": ModelConfig(coverage_features=True, presence_features=True),
    "lgtc-presence-top2": ModelConfig(presence_features=True, consumer_topk=2),
}
#: The task with the consumers' broadcasts observed (the networks that read them).
ENV_BC = EnvConfig(n_agents=5, n_consumers=3, max_steps=16, observe_coverage=True,
                   observe_presence=True, event_kinds=("loss", "join"), event_prob=1.0,
                   event_window=(0.1, 0.3))  # fmt: skip


def env_of(name: str) -> EnvConfig:
    """The task an exported network of ``CONFIGS`` is run on."""
    return ENV_BC if "presence" in name else ENV


def random_net(cfg: ModelConfig, seed: int = 0) -> LGTCNet:
    """A randomly initialized policy with every parameter perturbed (the learned-from-zero
    attention prior and the log-scales included), so no term of the network is trivial."""
    torch.manual_seed(seed)
    net = LGTCNet(cfg, "policy").eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return net


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = {}
    for name, cfg in CONFIGS.items():
        net = random_net(cfg)
        d = tmp_path_factory.mktemp(name)
        export_policy(net, env_of(name), d)
        out[name] = (net, d)
    return out


def _team_torch(net: LGTCNet, obs: Obs, x: torch.Tensor):
    with torch.no_grad():
        out, xn, _ = net(obs, x)
    return out.action(net.cfg.v_max), xn


@pytest.mark.parametrize("name", list(CONFIGS))
def test_recorded_episodes_match_through_both_graphs(exported, name):
    net, d = exported[name]
    env = env_of(name)
    p = parity(d, net, env, episodes=2, seed=3, steps=12)
    if env.event_prob == 0:
        assert p["agent_ticks"] == 2 * 12 * env.n_agents
    assert p["max_abs_diff_agent"] <= 1e-5, p
    assert p["max_abs_diff_team"] <= 1e-5, p


def _scene_obs(pos: torch.Tensor, active: torch.Tensor, radius: float = 1.0) -> Obs:
    env = ResourceEnv(ENV, batch_size=1, seed=7)
    o = env.observe()
    return Obs(pos, o.agent_supply, o.consumer_pos, o.consumer_demand, o.consumer_radius,
               o.kind_mode, normalized_adjacency(pos, radius, active), active)  # fmt: skip


@pytest.mark.parametrize(
    "name", ["lgtc-relative", "ippo-paper", "lgtc-relative-U3", "lgtc-relative-top2"]
)
def test_disabled_and_isolated_agents(exported, name):
    """A disabled agent sends nothing and outputs 0; an isolated one (J = 0 messages) acts on
    its own data; both as in the team tick."""
    net, d = exported[name]
    pos = torch.tensor([[[-0.9, -0.9], [0.1, 0.0], [0.2, 0.1], [0.15, -0.1], [0.9, 0.9]]])
    active = torch.tensor([[True, True, False, True, True]])
    obs = _scene_obs(pos, active, radius=0.5)  # agents 0 and 4 are isolated, 2 disabled
    F = net.cfg.state_features
    x = 0.3 * torch.randn(1, ENV.n_agents, F) * active.unsqueeze(-1)
    a_ref, x_ref = _team_torch(net, obs, x)
    agent = OnnxAgent(d)
    U = agent.manifest["unfolds"]
    for msg, step in (torch_agent_fns(net), (agent.message, agent.step)):
        a, xn = assembled_tick(msg, step, obs, x[0].numpy(), U)
        np.testing.assert_allclose(a, a_ref[0].numpy(), atol=1e-5)
        np.testing.assert_allclose(xn, x_ref[0].numpy(), atol=1e-5)
        assert np.all(a[2] == 0) and np.all(xn[2] == 0)
        assert np.abs(a[0]).sum() > 0 and np.abs(a[4]).sum() > 0


@pytest.mark.parametrize("name", ["ippo-presence", "lgtc-presence", "lgtc-presence-top2"])
def test_presence_and_coverage_are_read_as_in_the_team_tick(exported, name):
    """Agents at consumers (two at one, one at another, one disabled there): the per-agent
    graphs with the consumers' broadcasts (coverage, presence count) give the team tick's
    actions, and the broadcast matters (another presence count, another action)."""
    net, d = exported[name]
    env = ResourceEnv(replace(ENV_BC, event_prob=0.0), batch_size=1, seed=4)
    cp = env.consumer_pos[0]
    pos = torch.stack([cp[0], cp[0] + 0.02, cp[1], cp[1] - 0.01, torch.tensor([0.9, -0.9])])
    env.pos[0] = pos.to(env.pos.dtype)
    env.disable(3)
    obs = env.observe()
    assert obs.consumer_present[0].tolist()[:2] == [2.0, 1.0]
    F = net.cfg.state_features
    x = 0.3 * torch.randn(1, ENV_BC.n_agents, F) * obs.active.unsqueeze(-1)
    a_ref, _ = _team_torch(net, obs, x)
    agent = OnnxAgent(d)
    assert agent.manifest["broadcasts"] == [
        b for b in ("consumer_demand0", "consumer_supply", "consumer_present")
        if (b == "consumer_present") or net.cfg.coverage_features
    ]  # fmt: skip
    for msg, step in (torch_agent_fns(net), (agent.message, agent.step)):
        a, _ = assembled_tick(msg, step, obs, x[0].numpy(), agent.manifest["unfolds"])
        np.testing.assert_allclose(a, a_ref[0].numpy(), atol=1e-5)
    a_team, _ = OnnxTeam(d).tick(obs, x.numpy())
    np.testing.assert_allclose(a_team, a_ref.numpy(), atol=1e-5)
    other = replace(obs, consumer_present=obs.consumer_present + 3.0)
    a_other, _ = _team_torch(net, other, x)
    assert (a_other - a_ref).abs().max() > 1e-4


def test_step_ignores_message_order_and_zero_weight_messages(exported):
    _, d = exported["lgtc-relative"]
    agent = OnnxAgent(d)
    rng = np.random.default_rng(0)
    obs = ResourceEnv(ENV, 1, seed=2).observe().map(lambda v: v[0])
    F, D = agent.manifest["state_dim"], agent.manifest["message_dim"]
    x = rng.uniform(-0.5, 0.5, F).astype(np.float32)
    nbr = [agent.message(rng.uniform(-1, 1, 2), obs.agent_supply[k], obs.kind_mode, x * (k + 1) / 4)
           for k in range(3)]  # fmt: skip
    nm, nw = np.stack(nbr), np.full(3, 1 / 3, np.float32)
    own = (obs.agent_pos[0], obs.agent_supply[0], obs.consumer_pos, obs.consumer_demand,
           obs.consumer_radius, obs.kind_mode)  # fmt: skip
    a0, x0 = agent.step(*own, nm, nw, x)
    a1, x1 = agent.step(*own, nm[[2, 0, 1]], nw, x)
    junk = rng.uniform(-1, 1, (2, D)).astype(np.float32)
    a2, x2 = agent.step(*own, np.concatenate([nm, junk]), np.r_[nw, 0.0, 0.0], x)
    for a, xn in ((a1, x1), (a2, x2)):
        np.testing.assert_allclose(a, a0, atol=1e-6)
        np.testing.assert_allclose(xn, x0, atol=1e-6)
    # a neighbour's message does matter
    a3, _ = agent.step(*own, nm[:2], np.full(2, 0.5, np.float32), x)
    assert np.abs(a3 - a0).max() > 1e-4


def test_team_graph_has_dynamic_sizes(exported):
    """The same team graph runs at other N and M (and B), as the torch network does."""
    net, d = exported["lgtc-relative"]
    team = OnnxTeam(d)
    for n_agents, n_consumers, B in ((8, 2, 1), (4, 4, 3)):
        cfg = EnvConfig(n_agents=n_agents, n_consumers=n_consumers)
        obs = ResourceEnv(cfg, B, seed=1).observe()
        x = 0.2 * torch.randn(B, n_agents, net.cfg.state_features)
        a_ref, x_ref = _team_torch(net, obs, x)
        a, xn = team.tick(obs, x.numpy())
        np.testing.assert_allclose(a, a_ref.numpy(), atol=1e-5)
        np.testing.assert_allclose(xn, x_ref.numpy(), atol=1e-5)


def test_manifest(exported):
    net, d = exported["lgtc-relative"]
    m = load_manifest(d)
    assert m["dt"] == ENV.dt and m["v_max"] == net.cfg.v_max
    assert m["comm_radius"] == ENV.comm_radius and m["unfolds"] == 1
    c = net.cfg
    assert m["message_dim"] == c.dim + c.feat_dim + c.state_dim == m["message_layout"]["state"][1]
    step_in = {i["name"]: i for i in m["graphs"]["step"]["inputs"]}
    assert step_in["nbr_msg"]["shape"] == ["J", m["message_dim"]]
    assert step_in["consumer_pos"]["shape"] == ["M", c.dim]
    team_in = {i["name"]: i["shape"] for i in m["graphs"]["team"]["inputs"]}
    assert team_in["S"] == ["B", "N", "N"]
    assert m["model"]["encoder"] == "relative"
    assert load_manifest(exported["ippo-paper"][1])["state_dim"] == 0


def test_bad_export_input_is_refused(tmp_path):
    net = LGTCNet(ModelConfig(n_kinds=2), "value")
    with pytest.raises(ValueError, match="'policy'"):
        export_policy(net, EnvConfig(n_kinds=2, kinds_per_consumer=1), tmp_path)
    with pytest.raises(ValueError, match="n_kinds"):
        export_policy(LGTCNet(ModelConfig(n_kinds=2)), EnvConfig(), tmp_path)
    with pytest.raises(FileNotFoundError, match=r"manifest\.json"):
        load_manifest(tmp_path)
    for switch in ("rank_features", "claim_features"):  # inputs the protocol lacks
        with pytest.raises(ValueError, match=switch):
            export_policy(LGTCNet(ModelConfig(**{switch: True})), EnvConfig(), tmp_path)


def test_export_command_with_check(tmp_path, tiny_config, capsys):
    from lgtc.algos.runner import train
    from lgtc.cli import main

    run = tmp_path / "run"
    train(tiny_config(run, total=64))
    out = tmp_path / "onnx"
    main(["export", str(run), "--out", str(out), "--check", "--episodes", "2", "--steps", "6"])
    text = capsys.readouterr().out
    assert "largest action difference" in text
    p = json.loads((out / "parity.json").read_text())
    assert p["max_abs_diff_agent"] <= 1e-5 and p["episodes"] == 2
    m = load_manifest(out)
    assert m["config"]["algo"] == "lgtc-ippo" and m["n_agents"] == 3


def test_a_consumer_view_is_exported_with_enough_consumers(tmp_path):
    """The traced top-k keeps min(k, M) consumers of the export's M: fewer than k is refused."""
    net = random_net(ModelConfig(consumer_topk=4))
    with pytest.raises(ValueError, match=r"consumer_topk=4: export it with n_consumers >= 4"):
        export_policy(net, ENV, tmp_path)


def test_a_neighbour_cap_is_refused(tmp_path):
    """The runtime gives an agent every neighbour it hears, not its k nearest: a checkpoint
    trained with a cap would run another graph on the robots, so export refuses it."""
    net = random_net(ModelConfig())
    with pytest.raises(ValueError, match=r"env_cfg.comm_max_neighbors=8: the deploy protocol"):
        export_policy(net, replace(ENV, comm_max_neighbors=8), tmp_path)
    assert not any(tmp_path.iterdir())  # nothing written
