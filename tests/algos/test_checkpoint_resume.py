"""Checkpoints: round trip, safe loading, corrupt files, and exact resume after a kill."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest
import torch

from lgtc.algos import ALGOS
from lgtc.algos.runner import load_trainer, save_trainer, train
from lgtc.checkpoint import CheckpointError, load_checkpoint, resolve_checkpoint

COMMITTED = Path(__file__).resolve().parents[2] / "docs" / "results" / "checkpoints"


def params(tr) -> list[torch.Tensor]:
    return [p.detach().clone() for p in [*tr.policy.parameters(), *tr.value.parameters()]]


def test_checkpoint_round_trip(tmp_path, tiny_config):
    tr = train(tiny_config(tmp_path / "a", total=64))
    ck = save_trainer(tr, tmp_path / "b", wall_s=1.0)
    tr2, meta = load_trainer(ck)
    assert meta["update"] == 1 and meta["env_steps"] == 64
    assert all(torch.equal(a, b) for a, b in zip(params(tr), params(tr2)))
    assert torch.equal(tr.env.pos, tr2.env.pos) and torch.equal(tr.team.x_pi, tr2.team.x_pi)
    assert torch.equal(tr.gen.get_state(), tr2.gen.get_state())
    s1, s2 = tr.opt.state_dict()["state"], tr2.opt.state_dict()["state"]
    assert all(torch.equal(s1[k]["exp_avg"], s2[k]["exp_avg"]) for k in s1)


@pytest.mark.parametrize("algo", list(ALGOS))
def test_killed_and_resumed_run_matches_uninterrupted(tmp_path, tiny_config, algo):
    full = train(tiny_config(tmp_path / "full", algo))
    # "Kill" after the first iteration: a run of one iteration, extended and resumed.
    part_dir = tmp_path / "part"
    train(tiny_config(part_dir, algo, total=64))
    meta_before = (resolve_checkpoint(part_dir) / "meta.json").read_text()
    resumed = train(resume=part_dir, extend_to=3 * 64)
    assert resumed.iteration == 3 and resumed.cfg.run.total_steps == 3 * 64
    assert all(torch.equal(a, b) for a, b in zip(params(full), params(resumed)))
    rows = (part_dir / "progress.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3  # header + one row per iteration, none duplicated
    assert (part_dir / "checkpoints" / "step_0000000001" / "meta.json").read_text() == meta_before
    stored = json.loads((part_dir / "config.json").read_text())
    assert stored["run"]["total_steps"] == 3 * 64  # the new budget is the run's config


@pytest.mark.parametrize("name", sorted(p.name for p in COMMITTED.iterdir()))
def test_committed_checkpoints_load_into_the_state_they_hold(name):
    """The checkpoints of docs/results load, and the trainer's state is theirs: the same
    tensors under the same names (the layout of the trainer's state did not change; the
    environment's fields added since, absent from older checkpoints, take their defaults)."""
    rng = torch.get_rng_state()
    try:
        tensors, meta = load_checkpoint(resolve_checkpoint(COMMITTED / name))
        tr, _ = load_trainer(resolve_checkpoint(COMMITTED / name))
        again, extra = tr.state_dict()
    finally:
        torch.set_rng_state(rng)
    assert set(tensors) <= set(again)
    assert all(k.startswith("env.") for k in set(again) - set(tensors))
    assert [k for k in tensors if not torch.equal(again[k], tensors[k])] == []
    assert extra["optimizer"] == meta["optimizer"]
    assert tr.iteration == meta["update"] and tr.env is tr.teams[0].env


def test_saving_changes_nothing(tmp_path, tiny_config):
    """``state_dict`` has no side effect: a run saved after every iteration is the run that
    never saved, and two saves in a row are equal."""
    kw = {"mixed_sizes": ((4, 3),), "total": 3 * 64, "checkpoint_every": 10}
    quiet = train(tiny_config(tmp_path / "a", **kw))
    saved = train(tiny_config(tmp_path / "b", **{**kw, "checkpoint_every": 1}))
    assert all(torch.equal(a, b) for a, b in zip(params(quiet), params(saved)))
    (t1, m1), (t2, m2) = saved.state_dict(), saved.state_dict()
    assert m1 == m2 and sorted(t1) == sorted(t2) and all(torch.equal(t1[k], t2[k]) for k in t1)
    assert "team1.x_pi" in t1 and torch.equal(t1["team1.x_pi"], saved.teams[1].x_pi)


def test_loading_executes_no_code(tmp_path, tiny_config):
    tr = train(tiny_config(tmp_path / "a", total=64))
    ck = resolve_checkpoint(tmp_path / "a")
    # A pickle payload in place of the tensors must be rejected, not executed.
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (Path.touch, (marker,))

    (ck / "tensors.safetensors").write_bytes(pickle.dumps(Evil()))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(ck)
    assert not marker.exists()
    del tr


def test_truncated_or_missing_checkpoint_gives_clear_error(tmp_path, tiny_config):
    train(tiny_config(tmp_path / "a", total=64))
    ck = resolve_checkpoint(tmp_path / "a")
    data = (ck / "tensors.safetensors").read_bytes()
    (ck / "tensors.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(ck)
    (ck / "meta.json").write_text('{"format": "lgtc-checkpoint-v1", "st')
    with pytest.raises(CheckpointError, match=r"meta\.json"):
        load_checkpoint(ck)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nowhere")


def test_atomic_files_get_ordinary_permissions(tmp_path):
    import os

    from lgtc.checkpoint import atomic_write_text

    atomic_write_text(tmp_path / "a.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o666 & ~mask
