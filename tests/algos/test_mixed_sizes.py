"""Mixed team sizes (``TrainConfig.mixed_sizes``): one batch of environments per size, taken
in turn by the iterations, each keeping its episodes across iterations; the same networks
for every size; a mixed run resumes bit for bit; a run without it is unchanged."""

from __future__ import annotations

import pytest
import torch

from lgtc.algos import TrainConfig
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.runner import train
from lgtc.configio import from_dict, to_dict


def test_iterations_take_the_sizes_in_turn_and_keep_their_episodes(tiny_config, tmp_path):
    tr = PPOTrainer(tiny_config(tmp_path, mixed_sizes=((5, 3),)))
    assert [t.env.cfg.n_agents for t in tr.teams] == [3, 5]
    shapes = []
    for k in range(4):
        tr.iteration = k
        ro = tr.collect()
        shapes.append((ro.logp.shape[2], ro.obs.consumer_radius.shape[-1]))  # (N, M)
        steps = tr.env.steps.clone()
        tr.update(ro)
    assert shapes == [(3, 2), (5, 3), (3, 2), (5, 3)]
    # 16 steps per env per iteration, 12-step episodes: team 1's clock went on from its own
    # last step (32 steps in all), not from team 0's
    assert torch.equal(steps, torch.full_like(steps, 32 % 12))


def test_mixed_run_resumes_bit_for_bit(tiny_config, tmp_path):
    kw = {"mixed_sizes": ((4, 3), (2, 2))}
    full = train(tiny_config(tmp_path / "full", total=4 * 64, **kw))
    part = tmp_path / "part"
    train(tiny_config(part, total=2 * 64, **kw))
    resumed = train(resume=part, extend_to=4 * 64)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters()):
        assert torch.equal(a, b)
    for ta, tb in zip(full.teams, resumed.teams):
        assert torch.equal(ta.env.pos, tb.env.pos) and torch.equal(ta.x_pi, tb.x_pi)


def test_a_run_without_mixed_sizes_is_the_single_size_run(tiny_config, tmp_path):
    assert len(PPOTrainer(tiny_config(tmp_path / "a")).teams) == 1
    mixed = train(tiny_config(tmp_path / "b", mixed_sizes=((4, 2),), total=64))
    # the first iteration of a mixed run is the task's, identical to the single-size run's
    first = train(tiny_config(tmp_path / "c", total=64))
    for a, b in zip(first.policy.parameters(), mixed.policy.parameters()):
        assert torch.equal(a, b)


def test_mixed_sizes_are_validated_and_round_trip(tiny_config, tmp_path):
    cfg = tiny_config(tmp_path, mixed_sizes=((6, 4), (2, 1)))
    assert from_dict(TrainConfig, to_dict(cfg)).mixed_sizes == ((6, 4), (2, 1))
    for bad in (((0, 2),), ((3,),), ((3, 2.5),)):
        with pytest.raises(ValueError, match="mixed_sizes"):
            tiny_config(tmp_path, mixed_sizes=bad)
    with pytest.raises(ValueError, match="mixed_sizes"):
        tiny_config(tmp_path, algo="vdn-sac", mixed_sizes=((4, 2),))
