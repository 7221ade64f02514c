"""``compare``: every method end to end at tiny scale, files, resume, segments = one run."""

from __future__ import annotations

import json

import pytest
import torch

import lgtc.algos.runner as runner
from lgtc.algos.config import PPOConfig, SACConfig
from lgtc.checkpoint import load_checkpoint
from lgtc.env import EnvConfig
from lgtc.eval.compare import ALL_ALGOS, compare_command, run_config
from lgtc.models import ModelConfig

KW = {
    "env": EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=12, kinds_per_consumer=1),
    "model": ModelConfig(n_kinds=2, feat_dim=16, state_dim=8, encoder_hidden=16, hidden=(32,)),
    "ppo": PPOConfig(num_envs=4, rollout=64, batch_size=4, chunk_len=4, epochs=2),
    "sac": SACConfig(buffer_size=100, batch_size=8, learning_starts=24),
    "eval_episodes": 3, "eval_batch": 3, "eval_every": 64, "seeds": 1,
}  # fmt: skip


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    compare_command(total_steps=128, out=str(root), **KW)
    return root


def test_every_method_runs_and_writes_its_files(out):
    for algo in ALL_ALGOS:
        rec = json.loads((out / "runs" / f"{algo}_s0.json").read_text())
        assert rec["complete"] and [e["env_steps"] for e in rec["evals"]] == [0, 64, 128]
        for e in rec["evals"]:
            assert {"return_per_agent", "demand_satisfied", "collisions", "wall_s"} <= set(e)
        assert len(list((out / "train" / f"{algo}_s0" / "checkpoints").glob("step_*"))) == 1
    assert (out / "compare.png").stat().st_size > 0
    table = (out / "compare.md").read_text().strip().splitlines()
    assert len(table) == 2 + len(ALL_ALGOS) and "QMIX-SAC" in table[-1] and "± " in table[-1]


@pytest.mark.parametrize("algo", ["vdn-sac", "lgtc-ippo"])
def test_segmented_training_is_the_uninterrupted_run(out, tmp_path, algo):
    cfg = run_config(algo, 0, 128, tmp_path / algo, KW["env"], KW["model"], KW["ppo"], KW["sac"])
    runner.train(cfg)
    a, _ = load_checkpoint(out / "train" / f"{algo}_s0")
    b, _ = load_checkpoint(tmp_path / algo)
    assert a.keys() == b.keys()
    assert [k for k in a if not torch.equal(a[k], b[k])] == []


def test_rerun_skips_complete_runs_and_redraws_from_json_only(out, monkeypatch):
    def no_training(*a, **k):
        raise AssertionError("a complete run was trained again")

    monkeypatch.setattr(runner, "train", no_training)
    (out / "compare.png").unlink()
    compare_command(total_steps=128, out=str(out), **KW)
    assert (out / "compare.png").exists()
    with pytest.raises(ValueError, match="other settings"):
        compare_command(total_steps=128, out=str(out), **{**KW, "eval_episodes": 4})


def test_a_larger_budget_extends_the_runs(out):
    before = json.loads((out / "runs" / "ippo_s0.json").read_text())["evals"]
    compare_command(algos=("ippo",), total_steps=192, out=str(out), **KW)
    after = json.loads((out / "runs" / "ippo_s0.json").read_text())["evals"]
    assert [e["env_steps"] for e in after] == [0, 64, 128, 192]
    strip = [{k: v for k, v in e.items() if not k.endswith("_s")} for e in before]
    assert [{k: v for k, v in e.items() if not k.endswith("_s")} for e in after[:3]] == strip


def test_workers_give_the_same_runs_as_one_process(out, tmp_path):
    algos = ("ippo", "vdn-sac")
    compare_command(algos=algos, total_steps=128, out=str(tmp_path), workers=2, **KW)
    for algo in algos:
        a = json.loads((out / "runs" / f"{algo}_s0.json").read_text())["evals"][:3]
        b = json.loads((tmp_path / "runs" / f"{algo}_s0.json").read_text())["evals"]
        strip = lambda es: [{k: v for k, v in e.items() if not k.endswith("_s")} for e in es]  # noqa: E731
        assert strip(a) == strip(b)
    with pytest.raises(ValueError, match="workers"):
        compare_command(algos=algos, total_steps=128, out=str(tmp_path), workers=0, **KW)
