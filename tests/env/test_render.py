"""Rendering: frames, animations (GIF / MP4) and atomic writes."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.render import Snapshot, draw, render_frame, write_episode

CFG = EnvConfig(max_steps=12)


def snapshots(steps: int = 4, cfg: EnvConfig = CFG) -> list[Snapshot]:
    env = ResourceEnv(cfg, batch_size=2, seed=0)
    out = [Snapshot.from_env(env, 1)]
    for _ in range(steps):
        env.step(torch.full((2, cfg.n_agents, cfg.dim), 0.3))
        out.append(Snapshot.from_env(env, 1))
    return out


def test_frame_shape_and_not_blank():
    snap = snapshots(1)[-1]
    fr = render_frame(snap, dpi=50)
    assert fr.shape == (280, 360, 3) and fr.dtype == np.uint8
    h, w, _ = fr.shape
    arena = fr[int(0.1 * h) : int(0.9 * h), int(0.08 * w) : int(0.7 * w)]
    non_white = (arena < 200).any(-1).mean()
    assert non_white > 0.005  # agents, consumers, bars and links are drawn
    assert len(np.unique(arena.reshape(-1, 3), axis=0)) > 10  # several colours


def test_snapshot_copies_and_draws_disabled_and_3d():
    cfg = EnvConfig(dim=3, max_steps=10, discharging=True, drain_events=((0, 0),))
    env = ResourceEnv(cfg, batch_size=1, seed=2)
    env.step(torch.zeros(1, cfg.n_agents, 3))
    snap = Snapshot.from_env(env, 0)
    assert snap.agent_pos.shape == (cfg.n_agents, 3) and snap.step == 1
    env.pos += 0.1
    assert not np.allclose(snap.agent_pos, env.pos[0].numpy())  # a copy
    from matplotlib.figure import Figure

    draw(Figure().add_subplot(), snap)
    with pytest.raises(ValueError, match="env_index"):
        Snapshot.from_env(env, 1)


def test_gif_written_and_read_back(tmp_path):
    snaps = snapshots(4)
    out = write_episode(snaps, tmp_path / "ep.gif", fps=10, dpi=40)
    assert out.exists()
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == len(snaps)
    assert [p.name for p in tmp_path.iterdir()] == ["ep.gif"]  # no temp file left


def test_mp4_written(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 needs the lgtc[mp4] extra")
    snaps = snapshots(3)
    out = write_episode(snaps, tmp_path / "ep.mp4", fps=10, dpi=40)
    assert out.stat().st_size > 0
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    n = sum(1 for _ in reader)
    w, h = meta["size"]
    assert n == len(snaps) and w % 16 == 0 and h % 16 == 0


def test_bad_suffix_and_empty_give_clear_errors(tmp_path):
    with pytest.raises(ValueError, match=r"suffix '\.avi'.*\.gif"):
        write_episode(snapshots(0), tmp_path / "ep.avi")
    with pytest.raises(ValueError, match="empty"):
        write_episode([], tmp_path / "ep.gif")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_old_file(tmp_path, monkeypatch):
    target = tmp_path / "ep.gif"
    target.write_bytes(b"old")
    import lgtc.env.render as render

    def boom(*_a, **_k):
        raise RuntimeError("boom")

    monkeypatch.setattr(render, "render_frame", boom)
    with pytest.raises(RuntimeError, match="boom"):
        write_episode(snapshots(1), target)
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["ep.gif"]
