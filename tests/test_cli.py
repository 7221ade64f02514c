"""The command line: flags that would be silently ignored are refused, and a run trained,
extended and resumed through ``lgtc train``."""

from __future__ import annotations

import json

import pytest

from lgtc.cli import check_train_flags, main

TINY = [
    "--env.n-agents", "3", "--env.n-consumers", "2", "--env.n-kinds", "2",
    "--env.kinds-per-consumer", "1", "--env.max-steps", "12", "--model.n-kinds", "2",
    "--model.feat-dim", "8", "--model.state-dim", "4", "--model.encoder-hidden", "8",
    "--model.hidden", "16", "--run.num-envs", "2", "--run.iteration-steps", "32",
    "--ppo.batch-size", "2", "--ppo.chunk-len", "4", "--ppo.epochs", "1",
    "--no-tensorboard", "--no-progress", "--threads", "1",
]  # fmt: skip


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


def test_train_extend_and_resume_from_the_command_line(tmp_path, capsys):
    run = tmp_path / "run"
    main(["train", "--algo", "ippo", "--run.total-steps", "32", "--run-dir", str(run), *TINY])
    assert "1 iterations, 32 env steps" in capsys.readouterr().out
    main(["train", "--resume", str(run), "--extend-to", "64"])
    assert "2 iterations, 64 env steps" in capsys.readouterr().out
    assert json.loads((run / "config.json").read_text())["run"]["total_steps"] == 64
    assert len((run / "progress.csv").read_text().strip().splitlines()) == 1 + 2
