"""Mixed team sizes (``TrainConfig.mixed_sizes``): one batch of environments per size, taken
in turn by the iterations, each keeping its episodes across iterations; the same networks
for every size; a mixed run resumes bit for bit; a run without it is unchanged."""

from __future__ import annotations

import pytest
import torch

from lgtc.algos import TrainConfig
from lgtc.algos.config import load_train_config
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.runner import train
from lgtc.configio import from_dict, to_dict


def test_iterations_take_the_sizes_in_turn_and_keep_their_episodes(tiny_config, tmp_path):
    tr = PPOTrainer(tiny_config(tmp_path, mixed_sizes=((5, 3),), mixed_update="turns"))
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


@pytest.mark.parametrize(
    ("update", "sizes", "done", "total"),
    [("turns", ((4, 3), (2, 2)), 2, 4), ("joint", ((4, 3), (2, 2), (3, 1)), 1, 3)],
)
def test_mixed_run_resumes_bit_for_bit(tiny_config, tmp_path, update, sizes, done, total):
    kw = {"mixed_sizes": sizes, "mixed_update": update}
    full = train(tiny_config(tmp_path / "full", total=total * 64, **kw))
    part = tmp_path / "part"
    train(tiny_config(part, total=done * 64, **kw))
    resumed = train(resume=part, extend_to=total * 64)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters()):
        assert torch.equal(a, b)
    for ta, tb in zip(full.teams, resumed.teams):
        assert torch.equal(ta.env.pos, tb.env.pos) and torch.equal(ta.x_pi, tb.x_pi)


def test_a_run_without_mixed_sizes_is_the_single_size_run(tiny_config, tmp_path):
    assert len(PPOTrainer(tiny_config(tmp_path / "a")).teams) == 1
    mixed = train(
        tiny_config(tmp_path / "b", mixed_sizes=((4, 2),), mixed_update="turns", total=64)
    )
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


def test_joint_update_collects_every_size_each_iteration(tiny_config, tmp_path):
    cfg = tiny_config(tmp_path, mixed_sizes=((5, 3),), mixed_update="joint")
    tr = PPOTrainer(cfg)
    assert [t.env.B for t in tr.teams] == [2, 2]  # num_envs = 4 split between the sizes
    ro = tr.collect()
    assert [(r.logp.shape[1], r.logp.shape[2]) for r in ro] == [(2, 3), (2, 5)]  # (B, N)
    assert tr.env_steps == cfg.run.iteration_steps  # the same transitions per iteration
    assert all(int(t.env.steps[0]) == cfg.run.steps_per_env % 12 for t in tr.teams)
    before = [p.clone() for p in tr.policy.parameters()]
    logs = tr.update(ro)
    assert set(PPOTrainer.log_fields) <= set(logs)
    assert any(not torch.equal(a, b) for a, b in zip(before, tr.policy.parameters()))


def test_joint_step_averages_the_sizes_losses(tiny_config, tmp_path):
    """One joint gradient step on minibatches of both sizes moves the weights as a step on
    the mean of the two losses would (the same minibatches, fresh optimizer states)."""
    cfg = tiny_config(tmp_path, mixed_sizes=((5, 3),), mixed_update="joint")
    tr = PPOTrainer(cfg)
    mbs = [tr._sequences(r).select(torch.arange(2)) for r in tr.collect()]
    state = {k: v.clone() for k, v in tr.policy.state_dict().items()}
    grads = []
    for parts in ([mbs[0]], [mbs[1]]):
        tr.policy.load_state_dict(state)
        tr.opt.zero_grad(set_to_none=True)
        tr._loss(parts[0])[0].backward()
        grads.append([p.grad.clone() for p in tr.policy.parameters()])
    tr.policy.load_state_dict(state)
    tr.opt.zero_grad(set_to_none=True)
    torch.stack([tr._loss(m)[0] for m in mbs]).mean().backward()
    for g, g0, g1 in zip((p.grad for p in tr.policy.parameters()), *grads):
        torch.testing.assert_close(g, (g0 + g1) / 2)


def test_mixed_update_is_validated(tiny_config, tmp_path):
    with pytest.raises(ValueError, match="mixed_update"):
        tiny_config(tmp_path, mixed_sizes=((5, 3),), mixed_update="together")
    with pytest.raises(ValueError, match="mixed_update"):  # 4 environments, 5 sizes
        tiny_config(tmp_path, mixed_sizes=((5, 3), (4, 2), (2, 1), (6, 2)))
    cfg = tiny_config(tmp_path, mixed_sizes=((5, 3),))
    assert cfg.mixed_update == "joint"  # the default
    assert from_dict(TrainConfig, to_dict(cfg)).mixed_update == "joint"
    # 4 environments among 3 sizes: 2, 1, 1; the iteration's transitions are the same
    three = tiny_config(tmp_path, mixed_sizes=((5, 3), (4, 2)))
    assert three.team_num_envs == (2, 1, 1)
    tr = PPOTrainer(three)
    tr.collect()
    assert tr.env_steps == three.run.iteration_steps


def test_configs_stored_before_mixed_update_train_in_turns(tiny_config, tmp_path):
    d = to_dict(tiny_config(tmp_path, mixed_sizes=((5, 3),)))
    del d["mixed_update"]
    assert load_train_config(d).mixed_update == "turns"


def test_joint_run_logs_every_sizes_episode_figures(tiny_config, tmp_path, monkeypatch):
    """``mixed_update = 'joint'``: progress.csv has ``team{k}_*`` columns, and they hold what
    team k's own episode counter gave (the task's figures stay the row's own)."""
    import csv

    from lgtc.algos.ppo import SIZE_FIGURES
    from lgtc.algos.trainer import EpisodeStats

    popped: list[tuple[int, dict[str, float]]] = []
    pop = EpisodeStats.pop

    def spy(self: EpisodeStats) -> dict[str, float]:
        out = pop(self)
        popped.append((id(self), out))
        return out

    monkeypatch.setattr(EpisodeStats, "pop", spy)
    cfg = tiny_config(tmp_path, mixed_sizes=((5, 3), (2, 1)), mixed_update="joint", total=64)
    tr = train(cfg)
    rows = list(csv.DictReader((tmp_path / "progress.csv").open()))
    extra = [f"team{k}_{f}" for k in (1, 2) for f in SIZE_FIGURES]
    assert list(rows[0])[-len(extra) :] == extra
    # 16 steps per env, 12-step episodes: every env of every size finished one episode
    for k in (1, 2):
        mine = [o for i, o in popped if i == id(tr.teams[k].stats)]
        assert len(mine) == 1 and mine[0]["episodes"] == tr.teams[k].env.B
        for f in SIZE_FIGURES:
            assert float(rows[0][f"team{k}_{f}"]) == pytest.approx(mine[0][f], rel=1e-12)
    assert 0.0 <= float(rows[0]["team1_demand_satisfied"]) <= 1.0
    assert float(rows[0]["episodes"]) == tr.teams[0].env.B  # the task's own
