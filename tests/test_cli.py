"""The command line: a flag of the other algorithm section cannot parse, flags with
``--resume`` are refused, errors are one line, and a run trained, extended and resumed through
``lgtc train``."""

from __future__ import annotations

import errno
import json
import re
from dataclasses import replace
from pathlib import Path

import pytest

from lgtc.algos import TrainConfig
from lgtc.algos.presets import preset
from lgtc.cli import UserError, main, parse_train


@pytest.fixture
def tiny(tiny_flags) -> list[str]:
    return [*tiny_flags, "--no-tensorboard"]


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["sac", "--algo", "vdn-sac", "--ppo.lr", "1e-3"], "Unrecognized or misplaced options: --ppo.lr"),
        (["sac", "--algo=qmix-sac", "--ppo.epochs=2"], "--ppo.epochs"),
        (["--sac.alpha", "0.1"], "Unrecognized or misplaced options: --sac.alpha"),
        (["--algo", "vdn-sac"], "invalid choice 'vdn-sac' for argument '--algo'"),
        (["--resume", "runs/a", "--ppo.lr", "2e-3"], "--ppo.lr cannot be given with --resume"),
        (["--resume=runs/a", "--algo", "momappo"], "--algo cannot be given with --resume"),
        (["--resume", "runs/a", "sac"], "--algo cannot be given with --resume"),
        (["--extend-to", "100"], "--extend-to extends a finished run: give it with --resume"),
        (["--seed", "1", "--preset", "paper"], "--preset NAME must be the first flag"),
    ],
)  # fmt: skip
def test_flags_of_the_other_section_or_with_resume_do_not_parse(args, why, capsys):
    with pytest.raises(UserError, match=re.escape(why)):
        parse_train(args)
    with pytest.raises(SystemExit) as e:
        main(["train", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("lgtc: error: ") and why in err and err.count("\n") == 1


def test_the_flags_a_method_reads_are_accepted():
    a, _ = parse_train(["sac", "--algo", "vdn-sac", "--sac.lr", "1e-3", "--run.total-steps", "64"])
    assert (a.cfg.algo, a.cfg.sac.lr, a.cfg.run.total_steps) == ("vdn-sac", 1e-3, 64)
    a, _ = parse_train(["--ppo.lr", "2e-3", "--env.n-agents", "5"])  # ppo: named or not
    b, _ = parse_train(["ppo", "--ppo.lr", "2e-3", "--env.n-agents", "5"])
    d = preset("default")  # without --preset, a ppo method starts from it
    want = replace(d, ppo=replace(d.ppo, lr=2e-3), env=replace(d.env, n_agents=5))
    assert a == b and a.cfg == want
    a, _ = parse_train(["--resume", "runs/a", "--extend-to", "128", "--seed", "0"])  # unchanged
    assert (a.resume, a.extend_to, a.cfg) == ("runs/a", 128, d)
    a, _ = parse_train(["sac", "--algo", "vdn-sac"])  # a sac method starts from TrainConfig()
    assert a.cfg == replace(TrainConfig(), algo="vdn-sac")


def test_train_help_states_the_rules_and_table_one_names(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for rule in ("--preset NAME must come first", "a flag of the other section cannot parse",
                 "rollout 6144 is --run.iteration-steps", "batch 64 is --ppo.batch-size counted "
                 "in chunks"):  # fmt: skip
        assert rule in text.replace("``", ""), rule


def test_train_extend_and_resume_from_the_command_line(tmp_path, capsys, tiny):
    run = tmp_path / "run"
    main(["train", "--algo", "ippo", "--run.total-steps", "32", "--run-dir", str(run), *tiny])
    assert "1 iterations, 32 env steps" in capsys.readouterr().out
    main(["train", "--resume", str(run), "--extend-to", "64"])
    assert "2 iterations, 64 env steps" in capsys.readouterr().out
    assert json.loads((run / "config.json").read_text())["run"]["total_steps"] == 64
    assert len((run / "progress.csv").read_text().strip().splitlines()) == 1 + 2


def _fails(capsys, argv: list[str]) -> str:
    """Run ``lgtc ARGV``, expect exit status 2 and return its one stderr line."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2
    assert err.count("\n") == 1 and err.startswith("lgtc: error: ")
    return err.strip()


def test_user_errors_are_one_line_and_exit_2(tmp_path, capsys):
    assert _fails(capsys, ["train", "--ppo.lr", "-1"]) == (
        "lgtc: error: PPOConfig.lr=-1.0 is invalid: accepted values are a finite number > 0"
    )
    assert "--ppo.lr: could not convert string to float: 'abc'" in _fails(
        capsys, ["train", "--ppo.lr", "abc"]
    )
    assert "n_agents=2 is invalid: accepted values are >= n_consumers=4" in _fails(
        capsys, ["train", "--env.n-agents", "2", "--env.n-consumers", "4"]
    )
    assert _fails(capsys, ["train", "--resume", str(tmp_path / "none")]) == (
        f"lgtc: error: --resume {tmp_path / 'none'}: no such run directory"
    )
    assert "no checkpoint found at" in _fails(capsys, ["eval", str(tmp_path / "none")])
    bad = tmp_path / "bad" / "checkpoints" / "step_0000000001"
    bad.mkdir(parents=True)
    (bad / "meta.json").write_text("{")
    (bad.parent / "latest").write_text(bad.name + "\n")
    assert "meta.json is corrupt or truncated" in _fails(capsys, ["eval", str(tmp_path / "bad")])
    assert "Unrecognized options: --frobnicate, 3 (see --help)" in _fails(
        capsys, ["train", "--frobnicate", "3"]
    )
    for argv in (["frobnicate", "--help"], ["frobnicate"], ["experiment", "nope", "--help"]):
        assert "unknown command" in _fails(capsys, argv)
    from lgtc.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="corrupt"):  # --debug: the exception itself
        main(["eval", str(tmp_path / "bad"), "--debug"])


def test_train_into_a_run_directory_refuses_then_overwrites(tmp_path, capsys, tiny):
    run = tmp_path / "run"
    argv = ["train", "--algo", "ippo", "--run.total-steps", "32", "--run-dir", str(run), *tiny]
    main(argv)
    capsys.readouterr()
    assert _fails(capsys, argv) == (
        f"lgtc: error: {run} already holds a run (config.json, progress.csv, eval.csv, "
        f"checkpoints): continue it with --resume {run}, or replace it with --overwrite"
    )
    main([*argv, "--overwrite"])
    assert "1 iterations, 32 env steps" in capsys.readouterr().out
    assert "--overwrite starts a new run" in _fails(
        capsys, ["train", "--resume", str(run), "--overwrite"]
    )


def test_eval_warns_when_the_task_is_not_the_trained_one_and_render_shows_progress(
    tmp_path, capsys, tiny
):
    run = tmp_path / "run"
    main(["train", "--algo", "ippo", "--run.total-steps", "32", "--run-dir", str(run), *tiny])
    capsys.readouterr()
    main(["eval", str(run), "--episodes", "2", "--batch-size", "2", "--no-baselines"])
    assert capsys.readouterr().err == ""
    main(
        [
            "eval",
            str(run),
            "--episodes",
            "2",
            "--batch-size",
            "2",
            "--no-baselines",
            "--n-agents",
            "4",
        ]
    )
    err = capsys.readouterr().err
    assert err == ("lgtc: warning: evaluating on another task than the checkpoint was trained "
                   "on (n_agents: 3 -> 4)\n")  # fmt: skip
    main(["render", str(run), "--output", str(tmp_path / "ep.gif")])
    err = capsys.readouterr().err
    assert "episode: 100%" in err and "12/12" in err and "frames -> ep.gif: 100%" in err
    assert (tmp_path / "ep.gif").stat().st_size > 0


def test_eval_without_the_training_tasks_events(tmp_path, capsys, tiny):
    run = tmp_path / "run"
    events = ["--env.event-kinds", "loss2", "--env.event-prob", "1.0"]
    main(
        [
            "train",
            "--algo",
            "ippo",
            "--run.total-steps",
            "32",
            "--run-dir",
            str(run),
            *tiny,
            *events,
        ]
    )
    capsys.readouterr()
    common = ["eval", str(run), "--episodes", "4", "--batch-size", "2", "--no-baselines"]
    main([*common, "--output", str(tmp_path / "a.json")])
    assert capsys.readouterr().err == ""
    main([*common, "--no-events", "--output", str(tmp_path / "b.json")])
    err = capsys.readouterr().err
    assert "event_kinds: ('loss2',) -> ()" in err
    a = json.loads((tmp_path / "a.json").read_text())["ippo"]
    b = json.loads((tmp_path / "b.json").read_text())["ippo"]
    assert a != b  # two of three agents lost mid-episode changes what is served


def test_a_checkpoint_that_disagrees_with_its_meta_is_one_line(tmp_path, capsys, tiny):
    run = tmp_path / "run"
    main(["train", "--algo", "ippo", "--run.total-steps", "32", "--run-dir", str(run), *tiny])
    capsys.readouterr()
    ck = run / "checkpoints" / (run / "checkpoints" / "latest").read_text().strip()
    meta = json.loads((ck / "meta.json").read_text())
    for section, key, value in (("model", "feat_dim", 12), ("model", "n_kinds", 3)):
        bad = json.loads(json.dumps(meta))
        bad["config"][section][key] = value
        if key == "n_kinds":  # the task must agree with the network (TrainConfig checks it)
            bad["config"]["env"][key] = value
        (ck / "meta.json").write_text(json.dumps(bad))
        err = _fails(capsys, ["eval", str(run), "--episodes", "1", "--no-baselines"])
        trained = meta["config"]["model"][key]
        assert err == (
            f"lgtc: error: checkpoint {ck} does not match its meta.json: the config says "
            f"model.{key}={value} but the policy tensors were made with model.{key}={trained}"
        )


def test_a_failed_checkpoint_write_is_one_line_and_keeps_the_previous(
    tmp_path, capsys, tiny, monkeypatch
):
    import lgtc.checkpoint as checkpoint

    run = tmp_path / "run"
    argv = ["train", "--algo", "ippo", "--run.total-steps", "32", "--run-dir", str(run), *tiny]
    main(argv)
    capsys.readouterr()
    before = (run / "checkpoints" / "latest").read_text().strip()

    def full_disk(tensors, path):
        Path(path).write_bytes(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device", path)

    monkeypatch.setattr(checkpoint, "save_file", full_disk)
    with pytest.raises(SystemExit) as e:
        main(["train", "--resume", str(run), "--extend-to", "64"])
    err = capsys.readouterr().err
    assert e.value.code == 1 and err.count("\n") == 1
    ck = run / "checkpoints"
    assert err == (
        f"lgtc: error: could not write checkpoint {ck / 'step_0000000002'}: No space left on "
        f"device (errno {errno.ENOSPC}); the previous checkpoint {ck / before} is intact\n"
    )
    assert (ck / "latest").read_text().strip() == before
    assert sorted(p.name for p in ck.iterdir()) == sorted(["latest", "best", before])


def test_compare_takes_a_preset_as_its_base_and_ray_without_an_address():
    from lgtc.algos.presets import PAPER
    from lgtc.cli import compare_args
    from lgtc.experiments.compare import compare_base

    args, out = compare_args(["--preset", "paper", "--seeds", "2", "--ray", "--out", "x"])
    assert (args.base, args.seeds, args.ray, out) == (compare_base(PAPER), 2, "local", "x")
    assert compare_args(["--ray", "HEAD:6379"])[0].ray == "HEAD:6379"
    args, _ = compare_args(["--ppo.lr", "2e-3", "--sac.lr", "3e-4", "--threads", "2"])
    assert (args.base.ppo.lr, args.sac.lr, args.threads) == (2e-3, 3e-4, 2)
    sac = args.train_config("qmix-sac", 3, "r")
    assert (sac.algo, sac.sac.lr, sac.seed, sac.run_dir, sac.threads) == (
        "qmix-sac",
        3e-4,
        3,
        "r",
        2,
    )
    assert args.train_config("ippo", 1, "r").method.ppo.lr == 2e-3
    with pytest.raises(ValueError, match=r"base\.seed=3 is invalid.*use --first-seed"):
        compare_args(["--seed", "3"])
