"""``compare``: every method end to end at tiny scale, files, resume, evaluation through the
training hook = one uninterrupted run."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

import lgtc.algos.runner as runner
from lgtc.algos import ALGOS, PPOConfig, RunConfig, SACConfig
from lgtc.checkpoint import load_checkpoint
from lgtc.env import EnvConfig
from lgtc.experiments.compare import CompareArgs, compare_command, eval_points, run_compare
from lgtc.models import ModelConfig

ARGS = CompareArgs(
    env=EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=12, kinds_per_consumer=1),
    model=ModelConfig(n_kinds=2, feat_dim=16, state_dim=8, encoder_hidden=16, hidden=(32,)),
    run=RunConfig(total_steps=128, num_envs=4, iteration_steps=64),
    ppo=PPOConfig(batch_size=4, chunk_len=4, epochs=2),
    sac=SACConfig(buffer_size=100, batch_size=8, learning_starts=24),
    eval_episodes=3, eval_batch=3, eval_every=64, seeds=1,
)  # fmt: skip


def _untimed(evals: list[dict]) -> list[dict]:
    return [{k: v for k, v in e.items() if not k.endswith("_s")} for e in evals]


def with_steps(args: CompareArgs, total: int, **kw) -> CompareArgs:
    return replace(args, run=replace(args.run, total_steps=total), **kw)


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    compare_command(ARGS, out=str(root))
    return root


def test_every_method_runs_and_writes_its_files(out):
    for algo in ALGOS:
        rec = json.loads((out / "runs" / f"{algo}_s0.json").read_text())
        assert rec["complete"] and [e["env_steps"] for e in rec["evals"]] == [0, 64, 128]
        for e in rec["evals"]:
            assert {"return_per_agent", "demand_satisfied", "collisions", "wall_s"} <= set(e)
        assert len(list((out / "train" / f"{algo}_s0" / "checkpoints").glob("step_*"))) == 1
    assert (out / "compare.png").stat().st_size > 0
    table = (out / "compare.md").read_text().strip().splitlines()
    assert len(table) == 2 + len(ALGOS) and "QMIX-SAC" in table[-1] and "± " in table[-1]


@pytest.mark.parametrize("algo", ["vdn-sac", "lgtc-ippo"])
def test_evaluating_during_training_leaves_the_run_as_it_would_be(out, tmp_path, algo):
    cfg = ARGS.train_config(algo, 0, tmp_path / algo)
    runner.train(cfg)
    a, _ = load_checkpoint(out / "train" / f"{algo}_s0")
    b, _ = load_checkpoint(tmp_path / algo)
    assert a.keys() == b.keys()
    assert [k for k in a if not torch.equal(a[k], b[k])] == []


def test_eval_points_are_the_ends_of_iterations():
    assert eval_points(1600, 400, 64) == [448, 832, 1216, 1600]
    assert eval_points(128, 64, 64) == [64, 128]
    assert eval_points(100, 30, 64) == [64, 128]  # several multiples in one iteration: once


def test_rerun_skips_complete_runs_and_redraws_from_json_only(out, monkeypatch):
    def no_training(*a, **k):
        raise AssertionError("a complete run was trained again")

    monkeypatch.setattr(runner, "train", no_training)
    (out / "compare.png").unlink()
    compare_command(ARGS, out=str(out))
    assert (out / "compare.png").exists()
    with pytest.raises(ValueError, match="other settings"):
        compare_command(replace(ARGS, eval_episodes=4), out=str(out))


def test_a_larger_budget_extends_the_runs_without_editing_checkpoints(out):
    ck = out / "train" / "ippo_s0" / "checkpoints"
    latest = (ck / "latest").read_text().strip()
    meta_before = (ck / latest / "meta.json").read_text()
    before = json.loads((out / "runs" / "ippo_s0.json").read_text())["evals"]
    run_compare(with_steps(ARGS, 192, algos=("ippo",), keep_checkpoints=True), out)
    after = json.loads((out / "runs" / "ippo_s0.json").read_text())["evals"]
    assert [e["env_steps"] for e in after] == [0, 64, 128, 192]
    assert _untimed(after[:3]) == _untimed(before)
    assert (ck / latest / "meta.json").read_text() == meta_before  # no checkpoint edited
    config = json.loads((out / "train" / "ippo_s0" / "config.json").read_text())
    assert config["run"]["total_steps"] == 192


def test_workers_give_the_same_runs_as_one_process(out, tmp_path):
    algos = ("ippo", "vdn-sac")
    compare_command(replace(ARGS, algos=algos, workers=2), out=str(tmp_path))
    for algo in algos:
        a = json.loads((out / "runs" / f"{algo}_s0.json").read_text())["evals"][:3]
        b = json.loads((tmp_path / "runs" / f"{algo}_s0.json").read_text())["evals"]
        assert _untimed(a) == _untimed(b)
    with pytest.raises(ValueError, match="workers"):
        replace(ARGS, algos=algos, workers=0)
    with pytest.raises(ValueError, match="algos"):
        replace(ARGS, algos=("ppo",))


def test_the_figure_has_the_expert_and_the_heuristic_as_references(out):
    from lgtc.control.expert import Expert
    from lgtc.control.heuristic import NearestDemandHeuristic
    from lgtc.eval.rollout import run_episodes

    ref = json.loads((out / "reference.json").read_text())
    for name, pol in (
        ("expert", Expert(ARGS.env)),
        ("heuristic", NearestDemandHeuristic(ARGS.env)),
    ):
        r = run_episodes(ARGS.env, pol, ARGS.eval_episodes, ARGS.eval_seed, ARGS.eval_batch)
        assert ref[name]["demand_satisfied"] == r["demand_satisfied"]
        assert ref[name]["collisions_std"] == r["collisions_std"]
    assert (out / "compare.png").stat().st_size > 0
