"""Named recipes: the paper's literal Table I settings are kept as the preset 'paper', the
default recipe is ``TrainConfig()``; ``lgtc train --preset NAME`` starts from one; the
learning-rate schedule."""

from __future__ import annotations

from dataclasses import replace

import pytest

import lgtc.algos.runner as runner
from lgtc.algos import TrainConfig
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.presets import preset
from lgtc.cli import UserError, main, parse_train, pop_preset


def test_paper_preset_is_table_one_with_the_papers_network():
    p = preset("paper")
    m, ppo, run = p.model, p.ppo, p.run
    assert (m.encoder, m.feat_dim, m.state_dim, m.hidden) == ("paper", 64, 64, (256, 256))
    assert (ppo.lr, ppo.epochs, ppo.batch_size, ppo.clip, ppo.gamma, ppo.lam) == (
        2e-4, 4, 64, 0.2, 0.99, 0.95,
    )  # fmt: skip
    assert (ppo.max_grad_norm, ppo.ent_coef, ppo.anneal_lr) == (0.5, 0.0, False)
    assert (run.iteration_steps, run.num_envs) == (6144, 32)
    assert p.env == TrainConfig().env  # the same task and the paper's reward terms


def test_default_preset_is_the_default_config_and_unknown_names_are_refused():
    assert preset("default") == TrainConfig()
    with pytest.raises(ValueError, match="preset='table1' is invalid: accepted values are"):
        preset("table1")


def test_guided_preset_is_the_default_recipe_with_the_expert_as_teacher():
    g, d = preset("guided"), TrainConfig()
    assert g.teacher == "expert" and g.ppo.imitation_target == "both"
    assert replace(g, teacher=None, ppo=d.ppo, run=d.run) == d  # the same task and network
    assert (
        replace(g.ppo, imitation_target="consumer", imitation_steps=d.ppo.imitation_steps) == d.ppo
    )
    assert replace(g.run, total_steps=d.run.total_steps) == d.run
    assert g.ppo.imitation_coef > 0 and g.ppo.imitation_steps == g.run.total_steps  # 0 at the end


def test_cli_preset_is_the_base_that_flags_override(monkeypatch):
    seen = []
    monkeypatch.setattr(runner, "train", lambda cfg, **kw: seen.append(cfg) or _Done())
    main(["train", "--preset", "paper", "--ppo.epochs", "3", "--run-dir", "/nonexistent"])
    cfg = seen[0]
    assert cfg.model.encoder == "paper" and cfg.ppo.lr == 2e-4 and cfg.ppo.epochs == 3
    name, base, rest = pop_preset(["--preset=default", "--seed", "2"])
    assert (name, base, rest) == ("default", TrainConfig(), ["--seed", "2"])
    with pytest.raises(UserError, match="preset='nope' is invalid"):
        pop_preset(["--preset", "nope"])


class _Done:
    iteration, env_steps = 0, 0


def test_preset_with_resume_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--preset", "paper", "--resume", "runs/a"])
    assert e.value.code == 2
    assert "--preset cannot be given with --resume" in capsys.readouterr().err
    a, name = parse_train(["--preset", "paper", "--ppo.lr", "1e-3"])
    assert name == "paper" and a.cfg == replace(
        preset("paper"), ppo=replace(preset("paper").ppo, lr=1e-3)
    )


def test_annealed_learning_rate_falls_linearly_to_zero(tiny_config, tmp_path):
    cfg = tiny_config(tmp_path)
    cfg = replace(cfg, ppo=replace(cfg.ppo, anneal_lr=True))
    tr = PPOTrainer(cfg)
    n = cfg.run.n_iterations
    assert n >= 2
    assert tr.learning_rate() == cfg.ppo.lr
    tr.iteration = n // 2
    assert tr.learning_rate() == pytest.approx(cfg.ppo.lr * (1 - (n // 2) / n))
    tr.update(tr.collect())
    assert tr.opt.param_groups[0]["lr"] == tr.learning_rate()
    tr.iteration = n
    assert tr.learning_rate() == 0.0
    flat = PPOTrainer(replace(cfg, ppo=replace(cfg.ppo, anneal_lr=False)))
    flat.iteration = n - 1
    assert flat.learning_rate() == cfg.ppo.lr
