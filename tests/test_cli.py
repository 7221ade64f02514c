"""The command line: flags that would be silently ignored are refused, and a run trained,
extended and resumed through ``lgtc train``."""

from __future__ import annotations

import json

import pytest

from lgtc.cli import check_train_flags, main


@pytest.fixture
def tiny(tiny_flags) -> list[str]:
    return [*tiny_flags, "--no-tensorboard"]


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--algo", "vdn-sac", "--ppo.lr", "1e-3"], "--ppo.lr is a setting of the ppo methods; algo vdn-sac"),
        (["--algo=qmix-sac", "--ppo.epochs=2"], "--ppo.epochs is a setting of the ppo"),
        (["--sac.alpha", "0.1"], "--sac.alpha is a setting of the sac methods; algo lgtc-ippo"),
        (["--resume", "runs/a", "--ppo.lr", "1e-3"], "--ppo.lr cannot be given with --resume"),
        (["--resume=runs/a", "--algo", "ippo"], "--algo cannot be given with --resume"),
        (["--extend-to", "100"], "--extend-to extends a finished run: give it with --resume"),
    ],
)  # fmt: skip
def test_ignored_flags_are_refused_with_a_message(args, why, capsys):
    assert why in check_train_flags(args)
    with pytest.raises(SystemExit) as e:
        main(["train", *args])
    assert e.value.code == 2
    assert capsys.readouterr().err == f"lgtc: error: {check_train_flags(args)}\n"


def test_the_flags_a_method_reads_are_accepted():
    assert check_train_flags(["--algo", "vdn-sac", "--sac.lr", "1e-3", "--run.total-steps", "64"]) is None  # fmt: skip
    assert check_train_flags(["--ppo.lr", "1e-3", "--env.n-agents", "5"]) is None
    assert check_train_flags(["--resume", "runs/a", "--extend-to", "128"]) is None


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
    assert "unrecognized arguments: --frobnicate 3" in _fails(
        capsys, ["train", "--frobnicate", "3"]
    )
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


def test_compare_takes_a_preset_and_ray_without_an_address(monkeypatch):
    from lgtc.algos.presets import PAPER
    from lgtc.cli import compare_args

    args, out = compare_args(["--preset", "paper", "--seeds", "2", "--ray", "--out", "x"])
    assert (args.model, args.run, args.ppo, args.seeds, args.ray, out) == (
        PAPER.model, PAPER.run, PAPER.ppo, 2, "local", "x")  # fmt: skip
    assert compare_args(["--ray", "HEAD:6379"])[0].ray == "HEAD:6379"
