"""A small training run learns: demand satisfied clearly above the random policy's."""

from __future__ import annotations

import pytest
import torch

from lgtc.algos import PPOConfig, RunConfig, TrainConfig
from lgtc.algos.runner import train
from lgtc.env import EnvConfig
from lgtc.eval.policy import NetPolicy
from lgtc.eval.rollout import run_episodes
from lgtc.models import ModelConfig, clip_velocity

ENV = EnvConfig(n_agents=2, n_consumers=1, n_kinds=2, max_steps=50)


def random_policy(gen: torch.Generator):
    def act(env, obs):
        return clip_velocity(torch.randn(obs.agent_pos.shape, generator=gen), env.cfg.v_max)

    return act


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["lgtc-ippo", "ippo"])
def test_small_run_beats_random_policy(tmp_path, algo):
    cfg = TrainConfig(
        algo=algo, env=ENV,
        model=ModelConfig(n_kinds=2, feat_dim=32, state_dim=16, encoder_hidden=32, hidden=(64, 64)),
        run=RunConfig(num_envs=16, iteration_steps=800, total_steps=800 * 25),
        ppo=PPOConfig(batch_size=16, chunk_len=10, lr=1e-3),
        seed=1, run_dir=str(tmp_path / algo), checkpoint_every=100, tensorboard=False, progress=False,
    )  # fmt: skip
    tr = train(cfg)
    trained = run_episodes(ENV, NetPolicy(tr.policy), episodes=32, seed=99, batch_size=32)
    rand = run_episodes(
        ENV, random_policy(torch.Generator().manual_seed(0)), episodes=32, seed=99, batch_size=32
    )
    assert trained["demand_satisfied"] > rand["demand_satisfied"] + 0.15, (trained, rand)
    assert trained["return_per_agent"] > rand["return_per_agent"] + 1.0
