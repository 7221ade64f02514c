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


def test_guided_events_preset_is_guided_with_events_and_coverage():
    g, e = preset("guided"), preset("guided-events")
    assert e.env.event_kinds == ("drain", "loss", "loss2", "join", "demand")
    assert e.env.event_prob == 0.5 and e.env.observe_coverage and e.model.coverage_features
    back = replace(
        e,
        env=replace(e.env, event_kinds=(), event_prob=1.0, observe_coverage=False),
        model=replace(e.model, coverage_features=False),
    )
    assert back == g


def test_guided_adapt_preset_keeps_the_teacher_on():
    e, a = preset("guided-events"), preset("guided-adapt")
    assert replace(a, ppo=replace(a.ppo, imitation_steps=e.ppo.imitation_steps)) == e
    tr_coef = 1.0 - a.run.total_steps / a.ppo.imitation_steps  # the weight at the end
    assert a.ppo.imitation_coef * tr_coef > 0.99


def test_guided_presence_preset_is_guided_adapt_with_every_episode_an_event_and_presence():
    a, p = preset("guided-adapt"), preset("guided-presence")
    assert p.env.event_prob == 1.0 and p.env.observe_presence and p.model.presence_features
    back = replace(
        p,
        env=replace(p.env, event_prob=a.env.event_prob, observe_presence=False),
        model=replace(p.model, presence_features=False),
    )
    assert back == a
    # the run's own config.json (what P2 of docs/design.md stored) is this preset
    assert a.env.event_prob == 0.5 and not a.env.observe_presence


def test_guided_presence_ippo_preset_is_guided_presence_without_the_consensus_state():
    p, q = preset("guided-presence"), preset("guided-presence-ippo")
    assert q.algo == "ippo" and q.model_config.variant == "ippo" and not q.model_config.has_state
    assert replace(q, algo="lgtc-ippo") == p


def test_guided_curriculum_preset_switches_to_the_agent_loss_events_at_half_the_run():
    p, q = preset("guided-presence-ippo"), preset("guided-curriculum")
    assert replace(q, late_event_kinds=()) == replace(p, late_events_at=460_800)
    assert q.event_kinds_at(460_799) == p.env.event_kinds
    assert q.event_kinds_at(q.run.total_steps // 2) == ("drain", "loss", "loss2")


def test_guided_sizes_preset_trains_the_discharge_team_beside_the_task():
    p, q = preset("guided-presence-ippo"), preset("guided-sizes")
    assert replace(q, mixed_sizes=()) == p and q.mixed_update == "joint"
    assert [(e.n_agents, e.n_consumers) for e in q.team_envs] == [(10, 4), (5, 3)]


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


def test_the_algorithm_section_is_a_union_stored_flat_and_old_layouts_load():
    import json

    from lgtc.algos import PPOConfig, SACConfig
    from lgtc.algos.config import PPOMethod, SACMethod, load_train_config
    from lgtc.configio import to_dict

    sac = TrainConfig(algo="qmix-sac", sac=SACConfig(lr=3e-4), ppo=PPOConfig(lr=5.0))
    assert sac.method == SACMethod("qmix-sac", SACConfig(lr=3e-4))  # the ppo keyword unread
    with pytest.raises(AttributeError, match="qmix-sac is a sac method"):
        sac.ppo  # noqa: B018
    d = json.loads(json.dumps(to_dict(sac)))
    assert (d["algo"], d["sac"]["lr"], "ppo" in d, "method" in d) == (
        "qmix-sac",
        3e-4,
        False,
        False,
    )
    assert load_train_config(d) == sac
    old = {**d, "ppo": to_dict(PPOConfig(lr=7.0))}  # written before the union: both sections
    assert load_train_config(old) == sac
    old_ppo = {**to_dict(TrainConfig(algo="ippo")), "sac": to_dict(SACConfig())}
    assert load_train_config(old_ppo).method == PPOMethod("ippo", PPOConfig())
    cfg = replace(TrainConfig(), ppo=replace(TrainConfig().ppo, lr=2e-3))  # replace() keywords
    assert cfg.method == PPOMethod("lgtc-ippo", PPOConfig(lr=2e-3))
    assert replace(cfg, algo="vdn-sac").method == SACMethod("vdn-sac", SACConfig())
    with pytest.raises(ValueError, match=r"TrainConfig.method.algo='vdn-sac' is invalid"):
        PPOMethod("vdn-sac")


def test_dotted_overrides_are_parsed_as_their_field_and_validated():
    from lgtc.configio import override

    cfg = TrainConfig()
    assert override(cfg, "ppo.lr", "3e-4").ppo.lr == 3e-4
    assert override(cfg, "model.feat-dim", "16").model.feat_dim == 16
    assert override(cfg, "model.hidden", "64,64").model.hidden == (64, 64)
    assert override(cfg, "ppo.target_kl", "None").ppo.target_kl is None
    assert override(cfg, "algo", "ippo").algo == "ippo" and override(cfg, "seed", 4).seed == 4
    with pytest.raises(ValueError, match=r"PPOConfig.lr=-1.0 is invalid"):
        override(cfg, "ppo.lr", "-1")
    with pytest.raises(ValueError, match=r"sac\.lr: .*lgtc-ippo is a ppo method"):
        override(cfg, "sac.lr", "1e-3")
    with pytest.raises(
        ValueError, match=r"model\.nope: 'ModelConfig' object has no attribute 'nope'"
    ):
        override(cfg, "model.nope", "1")


def test_train_help_names_every_preset():
    from lgtc.algos.presets import PRESETS
    from lgtc.cli import _TRAIN_DOC

    missing = [name for name in PRESETS if f"``{name}``" not in _TRAIN_DOC]
    assert missing == []
