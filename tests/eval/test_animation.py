"""An episode of a policy as an animation: frames subsampled, written and measured."""

from __future__ import annotations

import imageio.v3 as iio
import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.eval.animation import record_episode

CFG = EnvConfig(max_steps=12)


def test_record_episode_subsamples(tmp_path):
    def towards_assigned(env: ResourceEnv, obs) -> torch.Tensor:
        tgt = env.consumer_pos.gather(
            1, env.assignment.clamp_min(0).unsqueeze(-1).expand(-1, -1, 2)
        )
        v = tgt - env.pos
        return v * (env.cfg.v_max / v.norm(dim=-1, keepdim=True).clamp_min(env.cfg.v_max))

    rec = record_episode(CFG, towards_assigned, seed=3, path=tmp_path / "ep.gif", every=2, dpi=40)
    assert rec.steps == CFG.max_steps and rec.frames == 1 + CFG.max_steps // 2
    assert iio.imread(rec.path, index=None).shape[0] == rec.frames
    assert 0.0 <= rec.demand_satisfied <= 1.0


def test_record_episode_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="suffix"):
        record_episode(CFG, lambda env, obs: torch.zeros(1, 10, 2), 0, tmp_path / "ep.avi")
    with pytest.raises(ValueError, match="every"):
        record_episode(CFG, lambda env, obs: torch.zeros(1, 10, 2), 0, tmp_path / "ep.gif", every=0)
    assert list(tmp_path.iterdir()) == []
