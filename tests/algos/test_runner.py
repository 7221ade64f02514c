"""The runner: a run's configuration (``RunConfig``, upgraded old layouts), its logged columns,
the ``on_iteration`` hook, and extending a finished run."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import pytest

from lgtc.algos import COMMON_FIELDS, RunConfig, TrainConfig, load_train_config
from lgtc.algos.config import upgrade_config_dict
from lgtc.algos.runner import load_trainer, train
from lgtc.configio import to_dict
from lgtc.eval.policy import load_networks

BEST = Path(__file__).parents[2] / "docs" / "results" / "checkpoints" / "lgtc-ippo-s1"


def test_run_config_is_validated_and_sized():
    run = RunConfig(total_steps=130, num_envs=4, iteration_steps=64)
    assert (run.steps_per_env, run.n_iterations) == (16, 3)
    with pytest.raises(ValueError, match=r"RunConfig.iteration_steps=66 .*multiple of num_envs=4"):
        RunConfig(num_envs=4, iteration_steps=66)
    with pytest.raises(ValueError, match=r"RunConfig.total_steps"):
        RunConfig(total_steps=0)


def test_bptt_chunks_must_tile_a_ppo_rollout_only(tiny_config, tmp_path):
    ppo = tiny_config(tmp_path).ppo
    with pytest.raises(ValueError, match=r"TrainConfig.ppo.chunk_len=5 .*divisor of .* = 16"):
        tiny_config(tmp_path, "ippo", ppo=replace(ppo, chunk_len=5))
    tiny_config(tmp_path, "vdn-sac", ppo=replace(ppo, chunk_len=5))  # SAC reads no ppo


def test_old_layout_is_upgraded_and_the_committed_checkpoint_loads():
    old = json.loads((BEST / "config.json").read_text())
    assert "run" not in old and "rollout" in old["ppo"]  # written before RunConfig
    cfg = load_train_config(old)
    assert cfg.run == RunConfig(old["ppo"]["total_steps"], old["ppo"]["num_envs"], old["ppo"]["rollout"])  # fmt: skip
    assert old == json.loads((BEST / "config.json").read_text())  # the input is not modified
    assert upgrade_config_dict(to_dict(cfg)) == to_dict(cfg)  # current dicts pass unchanged
    nets = load_networks(BEST)
    assert nets.cfg == cfg and nets.value is not None and nets.has_state
    tr, meta = load_trainer(BEST)
    assert tr.iteration == meta["update"] == 64 and tr.env_steps == 64 * cfg.run.iteration_steps


def test_hook_sees_every_iteration_and_logs_are_the_trainers_columns(tiny_config, tmp_path):
    seen = []
    cfg = tiny_config(tmp_path / "a", "ippo", total=3 * 64, checkpoint_every=2)
    tr = train(cfg, on_iteration=lambda t, logs: seen.append((t.iteration, t.env_steps, logs)))
    assert [(i, s) for i, s, _ in seen] == [(1, 64), (2, 128), (3, 192)]
    assert all(set(tr.log_fields) <= set(logs) for *_, logs in seen)
    with (tmp_path / "a" / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == (*COMMON_FIELDS, *tr.log_fields) and len(rows) == 3
    assert [float(r["env_steps"]) for r in rows] == [64.0, 128.0, 192.0]
    steps = sorted(p.name for p in (tmp_path / "a" / "checkpoints").glob("step_*"))
    assert steps == ["step_0000000002", "step_0000000003"]  # on schedule, and the last


def test_extending_is_checked(tiny_config, tmp_path):
    train(tiny_config(tmp_path / "a", "ippo", total=128))
    with pytest.raises(ValueError, match=r"extend_to=64 .*>= the run's total_steps=128"):
        train(resume=tmp_path / "a", extend_to=64)
    with pytest.raises(ValueError, match="resume"):
        train(tiny_config(tmp_path / "b", "ippo"), extend_to=256)
    with pytest.raises(ValueError, match="either"):
        train(TrainConfig(), resume=tmp_path / "a")
    tr = train(resume=tmp_path / "a")  # finished: nothing to do, nothing changed
    assert tr.iteration == 2 and tr.cfg.run.total_steps == 128


def test_training_time_leaves_out_the_hook(tmp_path, tiny_config):
    """``wall_s`` / ``cpu_s`` count the iterations only: time spent in ``on_iteration`` (an
    evaluation, say) is not training time.

    No bound on how fast an iteration is (a loaded machine makes any such bound flaky): the
    training time between the first and the last hook call must fit in the time that passed
    between them less the middle hook call, which it would exceed if the hook were counted."""
    import time

    seen: list[tuple[float, float]] = []
    spans: list[tuple[float, float, float, float]] = []  # wall and CPU at each hook's start / end

    def slow_hook(tr, logs):
        seen.append((logs["wall_s"], logs["cpu_s"]))
        w, t = time.perf_counter(), time.process_time()
        while time.process_time() - t < 1.0:  # busy: CPU and wall time both pass
            pass
        spans.append((w, t, time.perf_counter(), time.process_time()))

    train(tiny_config(tmp_path / "a", total=3 * 64), on_iteration=slow_hook)
    assert len(seen) == 3
    (w0, c0), (w2, c2) = seen[0], seen[-1]
    (_, _, w_end0, c_end0), (w_s1, c_s1, w_e1, c_e1), (w_s2, c_s2, _, _) = spans
    # the trainer's clocks are the same clocks; 1 ms of slack for the float sums
    assert 0 < w2 - w0 <= (w_s2 - w_end0) - (w_e1 - w_s1) + 1e-3
    assert 0 < c2 - c0 <= (c_s2 - c_end0) - (c_e1 - c_s1) + 1e-3
