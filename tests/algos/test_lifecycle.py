"""A run's lifecycle: a run directory is never overwritten by accident, a resumed run keeps its
TensorBoard history, only a few checkpoints and the best one are kept, and the loggers users
already use (W&B offline, MLflow) receive the config, the training scalars and the
evaluations."""

from __future__ import annotations

import csv
import json
import os

import pytest

from lgtc.algos.runner import RunDirError, train
from lgtc.checkpoint import resolve_checkpoint


def _steps(run) -> list[str]:
    return sorted(p.name for p in (run / "checkpoints").glob("step_*"))


def test_a_run_directory_holding_a_run_is_refused_unless_overwritten(tiny_config, tmp_path):
    run = tmp_path / "run"
    train(tiny_config(run, "ippo", total=64))
    (run / "notes.txt").write_text("mine")
    before = (run / "progress.csv").read_text()
    with pytest.raises(RunDirError, match=r"already holds a run .*--resume .*--overwrite"):
        train(tiny_config(run, "ippo", total=128))
    assert (run / "progress.csv").read_text() == before  # untouched
    train(tiny_config(run, "ippo", total=128), overwrite=True)
    rows = list(csv.DictReader((run / "progress.csv").open()))
    assert [float(r["env_steps"]) for r in rows] == [64, 128]
    assert json.loads((run / "config.json").read_text())["run"]["total_steps"] == 128
    assert (run / "notes.txt").read_text() == "mine"  # only the run's own files are replaced


def _tb_steps(run) -> list[int]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    return [e.step for e in acc.Scalars("train/env_steps")]


def test_resuming_keeps_the_tensorboard_history(tiny_config, tmp_path):
    run = tmp_path / "run"
    cfg = tiny_config(run, "ippo", total=3 * 64, tensorboard=True, checkpoint_every=2)
    train(cfg)  # checkpoints after iterations 2 and 3
    assert _tb_steps(run) == [64, 128, 192]
    # As if killed after logging iteration 3 but before its checkpoint: resume from step 128.
    root = run / "checkpoints"
    (root / "latest").write_text("step_0000000002\n")
    train(resume=run)
    assert _tb_steps(run) == [64, 128, 192]  # the steps before the checkpoint survive
    train(resume=run, extend_to=4 * 64)
    assert _tb_steps(run) == [64, 128, 192, 256]


def test_only_the_newest_checkpoints_and_the_best_are_kept(tiny_config, tmp_path):
    run = tmp_path / "run"
    scores = iter([0.5, 0.9, 0.1, 0.2, 0.3, 0.4])
    train(tiny_config(run, "ippo", total=6 * 64, keep_checkpoints=2), evaluate=lambda tr: {"demand_satisfied": next(scores), "collisions": 1.0})  # fmt: skip
    best = resolve_checkpoint(run / "checkpoints" / "best")
    assert best.name == "step_0000000002"  # the 0.9
    assert json.loads((best / "meta.json").read_text())["score"] == 0.9
    assert _steps(run) == ["step_0000000002", "step_0000000005", "step_0000000006"]
    assert resolve_checkpoint(run).name == "step_0000000006"
    evals = list(csv.DictReader((run / "eval.csv").open()))
    assert [float(r["demand_satisfied"]) for r in evals] == [0.5, 0.9, 0.1, 0.2, 0.3, 0.4]
    assert [int(r["env_steps"]) for r in evals] == [64 * k for k in range(1, 7)]
    train(tiny_config(tmp_path / "all", "ippo", total=3 * 64, keep_checkpoints=0))
    assert len(_steps(tmp_path / "all")) == 3


def test_a_budget_below_one_iteration_is_said_in_words(tiny_config, tmp_path, capsys):
    tr = train(tiny_config(tmp_path / "r", "ippo", total=10))
    assert tr.env_steps == 64
    err = capsys.readouterr().err
    assert "run.total_steps=10 is less than one iteration (run.iteration_steps=64)" in err
    assert "trains one whole iteration, 64 env steps" in err


def test_the_progress_bar_says_when_no_episode_has_ended(tiny_config, tmp_path, capsys):
    from lgtc.env import EnvConfig

    env = EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=100, kinds_per_consumer=1)
    train(tiny_config(tmp_path / "r", "ippo", total=64, env=env, progress=True))
    err = capsys.readouterr().err
    assert "ret=none yet (no episode ended; one lasts 100 steps)" in err
    assert "nan" not in err


def test_wandb_offline_gets_config_training_and_evaluation(tiny_config, tmp_path, monkeypatch):
    wandb = pytest.importorskip("wandb", reason="needs the lgtc[wandb] extra")
    monkeypatch.setenv("WANDB_MODE", "offline")  # no network
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = tmp_path / "run"
    cfg = tiny_config(run, "ippo", total=2 * 64, logger="csv,wandb", checkpoint_every=2)
    seen = []

    def look(tr, logs):  # the live W&B run, as the loggers left it after this iteration
        seen.append((dict(wandb.run.config), dict(wandb.run.summary)))

    train(cfg, evaluate=lambda tr: {"demand_satisfied": 0.25}, on_iteration=look)
    (config, s1), (_, s2) = seen
    assert config["algo"] == "ippo" and config["run"]["total_steps"] == 128
    assert s1["env_steps"] == 64 and "eval/demand_satisfied" not in s1
    assert s2["env_steps"] == 128 and s2["train/iteration"] == 2.0
    assert s2["eval/demand_satisfied"] == 0.25
    rid = (run / "wandb_id").read_text().strip()
    files = list((run / "wandb").glob(f"offline-run-*-{rid}/run-{rid}.wandb"))
    assert len(files) == 1 and files[0].stat().st_size > 0  # written for a later `wandb sync`
    assert wandb.run is None  # finished


def test_mlflow_gets_config_training_and_evaluation(tiny_config, tmp_path, monkeypatch):
    pytest.importorskip("mlflow", reason="needs the lgtc[mlflow] extra")
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    run = tmp_path / "run"
    cfg = tiny_config(run, "ippo", total=2 * 64, logger="mlflow", checkpoint_every=1)
    scores = iter([0.1, 0.3])
    train(cfg, evaluate=lambda tr: {"demand_satisfied": next(scores)})
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=(run / "mlruns").resolve().as_uri())
    r = client.get_run((run / "mlflow_run_id").read_text().strip())
    assert r.info.status == "FINISHED"
    assert r.data.params["algo"] == "ippo" and r.data.params["run.total_steps"] == "128"
    hist = client.get_metric_history(r.info.run_id, "eval/demand_satisfied")
    assert [(m.step, m.value) for m in hist] == [(64, 0.1), (128, 0.3)]
    steps = client.get_metric_history(r.info.run_id, "train/env_steps")
    assert [m.step for m in steps] == [64, 128]
    assert not (run / "progress.csv").exists()  # 'csv' not asked for
    assert os.path.isdir(run / "mlruns")


def test_unknown_loggers_and_missing_extras_are_named(tiny_config, tmp_path):
    with pytest.raises(ValueError, match=r"TrainConfig.logger='csv,neptune' is invalid"):
        tiny_config(tmp_path, logger="csv,neptune")
    with pytest.raises(ValueError, match="keep_checkpoints"):
        tiny_config(tmp_path, keep_checkpoints=-1)
