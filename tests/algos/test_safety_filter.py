"""``TrainConfig.safety_filter``: the training rollouts send the sampled commands through the
decentralized CBF filter, as a robot runs the policy; the stored actions and log-probabilities
stay the network's own sample."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.algos import TrainConfig
from lgtc.algos.ppo import PPOTrainer
from lgtc.control.cbf import CBFConfig, CBFFilter
from lgtc.models import clip_velocity


def _record_steps(tr: PPOTrainer) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Wrap the team's ``env.step`` to keep (positions before, commands applied) per step."""
    env, seen = tr.env, []
    step = env.step

    def spy(u):
        seen.append((env.pos.clone(), u.clone()))
        return step(u)

    env.step = spy
    return seen


def test_the_environment_gets_the_filtered_commands(tiny_config, tmp_path):
    cfg = replace(tiny_config(tmp_path), safety_filter=True)
    tr = PPOTrainer(cfg)
    seen = _record_steps(tr)
    obs0 = tr.team.obs
    ro = tr.collect()
    cbf = CBFFilter(CBFConfig.from_env(cfg.env))
    raw = clip_velocity(ro.actions[0], cfg.env.v_max)
    want = cbf.filter(obs0.agent_pos, raw, obs0.S, obs0.active)
    assert torch.equal(seen[0][1], want)
    # what is stored (and scored by the log-probabilities) is the network's own sample
    torch.testing.assert_close(ro.logp[0], tr.policy(obs0, None)[0].log_prob(ro.actions[0]))


def test_without_the_switch_the_commands_are_the_clipped_sample(tiny_config, tmp_path):
    tr = PPOTrainer(tiny_config(tmp_path))
    seen = _record_steps(tr)
    ro = tr.collect()
    for (_, u), a in zip(seen, ro.actions):
        assert torch.equal(u, clip_velocity(a, tr.cfg.env.v_max))


def test_the_filter_acts_in_a_crowd(tiny_config, tmp_path):
    """Agents started in a row 0.105 apart (inside the filter's 0.11, outside the env's 0.1):
    the filter changes the sampled commands, and no pair comes closer than the env's collision
    distance during the rollout."""
    cfg = replace(tiny_config(tmp_path), safety_filter=True)
    tr = PPOTrainer(cfg)
    env = tr.env
    row = torch.tensor([[0.0, 0.0], [0.105, 0.0], [0.21, 0.0]], dtype=env.pos.dtype)
    env.pos = row.expand_as(env.pos).clone()
    tr.team.obs = env.observe()
    seen = _record_steps(tr)
    ro = tr.collect()
    changed = [
        not torch.equal(u, clip_velocity(a, cfg.env.v_max)) for (_, u), a in zip(seen, ro.actions)
    ]
    assert changed[0]
    for pos, _ in seen:
        d = (pos.unsqueeze(2) - pos.unsqueeze(1)).norm(dim=-1)
        d = d + 9 * torch.eye(pos.shape[1], dtype=d.dtype)
        assert float(d.min()) >= cfg.env.collision_eps


def test_safety_filter_is_for_the_ppo_methods():
    with pytest.raises(ValueError, match="safety_filter"):
        TrainConfig(algo="vdn-sac", safety_filter=True)
    with pytest.raises(ValueError, match="safety_filter"):
        TrainConfig(safety_filter=1)
