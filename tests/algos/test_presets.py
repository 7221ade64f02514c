"""Named recipes: ``default`` (the recommended recipe, pinned field by field), ``lgtc`` (the
same with the paper's network) and ``paper`` (Table I); ``lgtc train --preset NAME`` starts
from one, ``default`` without it; the recipes that were presets before reproduce from the flags
docs/experiments/recipes.md gives; the learning-rate schedule."""

from __future__ import annotations

import json
import re
import shlex
from dataclasses import replace
from pathlib import Path

import pytest

import lgtc.algos.runner as runner
from lgtc.algos import TrainConfig
from lgtc.algos.config import PPOConfig, RunConfig, load_train_config
from lgtc.algos.ppo import PPOTrainer
from lgtc.algos.presets import PRESETS, preset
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


#: The recipes that were presets before the three of today, as they were defined (literals:
#: docs/experiments/recipes.md writes each as flags, and the test below parses them).
_PURE_RL = TrainConfig()
_GUIDED = TrainConfig(
    teacher="expert",
    run=RunConfig(total_steps=921_600),
    ppo=PPOConfig(imitation_target="both", imitation_steps=921_600),
)
_KINDS = ("drain", "loss", "loss2", "join", "demand")
_GUIDED_EVENTS = replace(
    _GUIDED,
    env=replace(_GUIDED.env, event_kinds=_KINDS, event_prob=0.5, observe_coverage=True),
    model=replace(_GUIDED.model, coverage_features=True),
)
_GUIDED_ADAPT = replace(_GUIDED_EVENTS, ppo=replace(_GUIDED_EVENTS.ppo, imitation_steps=10**8))
_GUIDED_PRESENCE = replace(
    _GUIDED_ADAPT,
    env=replace(_GUIDED_ADAPT.env, event_prob=1.0, observe_presence=True),
    model=replace(_GUIDED_ADAPT.model, presence_features=True),
)
_GUIDED_PRESENCE_IPPO = replace(_GUIDED_PRESENCE, algo="ippo")
_GUIDED_CURRICULUM = replace(
    _GUIDED_PRESENCE_IPPO, late_event_kinds=("drain", "loss", "loss2"), late_events_at=460_800
)
_GUIDED_SIZES = replace(_GUIDED_PRESENCE_IPPO, mixed_sizes=((5, 3),))
OLD = {
    "TrainConfig(),": _PURE_RL,
    "guided": _GUIDED,
    "guided-events": _GUIDED_EVENTS,
    "guided-adapt": _GUIDED_ADAPT,
    "guided-presence": _GUIDED_PRESENCE,
    "guided-presence-ippo": _GUIDED_PRESENCE_IPPO,
    "guided-curriculum": _GUIDED_CURRICULUM,
    "guided-sizes": _GUIDED_SIZES,
}
RECIPES = Path(__file__).parents[2] / "docs" / "experiments" / "recipes.md"
STORED = Path(__file__).parents[2] / "docs" / "results" / "checkpoints" / "default"


def test_default_preset_is_the_recommended_recipe_field_by_field():
    d, base = preset("default"), TrainConfig()
    assert d == TrainConfig(
        algo="ippo",
        teacher="expert",
        mixed_sizes=((5, 3),),
        env=replace(base.env, event_kinds=_KINDS, event_prob=1.0, observe_coverage=True,
                    observe_presence=True),
        model=replace(base.model, coverage_features=True, presence_features=True),
        run=RunConfig(total_steps=921_600),
        ppo=PPOConfig(imitation_target="both", imitation_steps=100_000_000),
    )  # fmt: skip
    assert d == _GUIDED_SIZES
    assert d.model_config.variant == "ippo" and not d.model_config.has_state
    assert [(e.n_agents, e.n_consumers) for e in d.team_envs] == [(10, 4), (5, 3)]
    assert d.ppo.imitation_coef * (1.0 - d.run.total_steps / d.ppo.imitation_steps) > 0.99
    # the stored config of the committed recommended checkpoint: this recipe, field by field
    stored = load_train_config(json.loads((STORED / "config.json").read_text()))
    same = dict(run_dir=d.run_dir, threads=d.threads, progress=d.progress)
    assert stored.seed == 0 and replace(stored, **same) == d


def test_lgtc_preset_is_the_recipe_with_the_papers_network_and_unknown_names_are_refused():
    q = preset("lgtc")
    assert q.algo == "lgtc-ippo" and q.model_config.has_state
    assert replace(q, algo="ippo") == preset("default")
    assert tuple(PRESETS) == ("default", "lgtc", "paper")
    with pytest.raises(ValueError, match="preset='table1' is invalid: accepted values are"):
        preset("table1")


@pytest.mark.parametrize("old", ["guided", "guided-sizes", "guided-presence-ippo"])
def test_a_removed_preset_fails_naming_the_accepted_ones(old, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--preset", old, "--run-dir", "/nonexistent"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"preset={old!r} is invalid: accepted values are ('default', 'lgtc', 'paper')" in err


def test_the_documented_flags_reproduce_every_removed_preset():
    lines = re.findall(r"^lgtc train (.*?)\s+# was: (\S+)", RECIPES.read_text(), flags=re.M)
    assert sorted(name for _, name in lines) == sorted(OLD)
    for flags, name in lines:
        a, given = parse_train(shlex.split(flags))
        assert given is None  # no preset: the flags are relative to ``default``
        assert replace(a.cfg, run_dir=OLD[name].run_dir) == OLD[name], name
    assert preset("default") == _GUIDED_SIZES and preset("default") != _PURE_RL


def test_train_without_a_preset_starts_from_default_and_compare_from_train_config():
    a, name = parse_train(["--seed", "3"])
    assert name is None and a.cfg == replace(preset("default"), seed=3)
    from lgtc.cli import compare_default
    from lgtc.experiments.compare import CompareArgs

    assert compare_default([])[0] == CompareArgs.from_preset(TrainConfig())


def test_cli_preset_is_the_base_that_flags_override(monkeypatch):
    seen = []
    monkeypatch.setattr(runner, "train", lambda cfg, **kw: seen.append(cfg) or _Done())
    main(["train", "--preset", "paper", "--ppo.epochs", "3", "--run-dir", "/nonexistent"])
    cfg = seen[0]
    assert cfg.model.encoder == "paper" and cfg.ppo.lr == 2e-4 and cfg.ppo.epochs == 3
    name, base, rest = pop_preset(["--preset=lgtc", "--seed", "2"])
    assert (name, base, rest) == ("lgtc", preset("lgtc"), ["--seed", "2"])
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


def test_demo_trains_the_default_recipe_and_refuses_a_removed_one(tmp_path):
    import inspect

    from lgtc.eval.commands import demo_command

    assert inspect.signature(demo_command).parameters["recipe"].default == "default"
    with pytest.raises(ValueError, match="preset='guided-presence-ippo' is invalid: accepted"):
        demo_command(out=str(tmp_path), recipe="guided-presence-ippo")
    assert list(tmp_path.iterdir()) == []  # nothing written
