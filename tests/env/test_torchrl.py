"""TorchRL interop: our ``EnvBase`` passes torchrl's spec check, a collector gathers batches
with a torchrl policy module, its TensorDicts hold the env's own observation, and torchrl's
``PettingZooWrapper`` runs on our PettingZoo env."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("torchrl", reason="the TorchRL env needs the lgtc[torchrl] extra")

from tensordict.nn import TensorDictModule
from torchrl.envs.utils import check_env_specs

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.torchrl import ResourceTorchRLEnv, obs_from_tensordict

CFG = EnvConfig(n_agents=4, n_consumers=2, n_kinds=2, kinds_per_consumer=1, max_steps=6)


def test_specs_match_the_data():
    env = ResourceTorchRLEnv(CFG, num_envs=3, seed=1)
    check_env_specs(env)
    obs = env.full_observation_spec["agents", "observation"]
    assert obs["neighbours"].shape == (3, 4, 4) and obs["consumer_demand"].shape == (3, 4, 2, 2)
    assert env.full_reward_spec["agents", "reward"].shape == (3, 4, 1)
    assert env.full_action_spec["agents", "action"].shape == (3, 4, 2)


def test_the_tensordict_is_the_envs_own_observation_and_reward():
    tenv = ResourceTorchRLEnv(CFG, num_envs=2, seed=5)
    raw = ResourceEnv(CFG, batch_size=2, seed=5, dtype=torch.float32)
    td = tenv.reset()
    o = raw.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        got = obs_from_tensordict(td)
        for f in ("agent_pos", "agent_supply", "consumer_pos", "consumer_demand", "S", "active"):
            torch.testing.assert_close(getattr(got, f), getattr(o, f), rtol=0, atol=0)
        u = torch.rand(2, 4, 2, generator=gen) * 0.8 - 0.4
        td["agents", "action"] = u
        td = tenv.step(td)["next"]
        o, r, _, _, info = raw.step(u)
        torch.testing.assert_close(td["agents", "reward"][..., 0], r, rtol=0, atol=0)
        torch.testing.assert_close(td["agents", "info", "rw_g"][..., 0], info["terms"]["rw_g"])


def test_a_collector_gathers_batches_with_a_torchrl_policy():
    from torchrl.collectors import Collector
    from torchrl.modules import MultiAgentMLP

    env = ResourceTorchRLEnv(CFG, num_envs=2, seed=0)
    mlp = MultiAgentMLP(n_agent_inputs=2 + 2, n_agent_outputs=2, n_agents=4, centralized=False,
                        share_params=True, depth=1, num_cells=16)  # fmt: skip

    class Act(torch.nn.Module):
        def forward(self, pos, supply):
            return torch.tanh(mlp(torch.cat([pos, supply], -1)))

    policy = TensorDictModule(
        Act(),
        in_keys=[("agents", "observation", "agent_pos"), ("agents", "observation", "supply")],
        out_keys=[("agents", "action")],
    )
    collector = Collector(env, policy, frames_per_batch=2 * 8, total_frames=3 * 16)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 3
    for b in batches:
        assert b.batch_size == (2, 8)
        assert b["next", "agents", "reward"].shape == (2, 8, 4, 1)
        assert torch.isfinite(b["next", "agents", "reward"]).all()
    # Episodes of 6 steps: the collector saw them end and reset the environments.
    done = torch.cat([b["next", "truncated"] for b in batches], dim=1)
    assert done.sum() >= 2 * 3


def test_torchrls_pettingzoo_wrapper_runs_on_our_pettingzoo_env():
    pytest.importorskip("pettingzoo", reason="needs the lgtc[pettingzoo] extra")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    from lgtc.env.pettingzoo import ResourceParallelEnv

    env = PettingZooWrapper(ResourceParallelEnv(CFG), use_mask=True)
    check_env_specs(env)
    td = env.rollout(4)
    obs = td["next", "agent", "observation"]  # grouped by the agents' name prefix
    assert obs.shape == (4, 4, CFG.obs_dim + CFG.n_agents)  # the neighbours' row is there
