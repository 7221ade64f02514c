"""Matplotlib view of one environment's state, frames and episode animations (GIF / MP4).

A :class:`Snapshot` copies what the picture needs from one environment of a batched
:class:`~lgtc.env.core.ResourceEnv` (numpy, so it outlives the env). :func:`draw` paints it on
an ``Axes``; :func:`render_frame` returns an RGB array with the Agg canvas (no display, no
pyplot state); :func:`write_episode` writes frames to ``.gif`` (imageio / Pillow) or ``.mp4``
(imageio-ffmpeg, H.264), atomically (``lgtc.eval.animation.record_episode`` runs an episode and
writes its animation). In 3-D (``dim = 3``) the view is the x-y projection.

Legend of the picture: agents are dots in the colour of the kind they carry most of, with
small bars of their supply per kind (outline: initial supply, filled: current); consumers are
red dots inside their interaction-area circle, with demand bars per demanded kind (outline:
initial demand, filled: outstanding; hatched: persistent kind, plain: instantaneous);
communication links (``S_ij > 0``) are thin grey lines; the assignment of Eq. QP is a faint
dotted line from the agent to its consumer; disabled agents are grey with an ``x``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from lgtc.checkpoint import publish
from lgtc.env.config import PERSISTENT
from lgtc.env.core import ResourceEnv
from lgtc.env.graph import support_matrix
from lgtc.validation import require_extra

#: One colour per resource kind (cycled); no red, which marks consumers.
KIND_COLORS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
)
CONSUMER_COLOR = "#d62728"
DISABLED_COLOR = "#9e9e9e"
SUFFIXES = (".gif", ".mp4")


@dataclass(frozen=True)
class Snapshot:
    """The state of ONE environment, as numpy copies. N agents, M consumers, K kinds, n dims."""

    agent_pos: np.ndarray  # [N, n]
    supply: np.ndarray  # [N, K] current supplies
    supply0: np.ndarray  # [N, K] supplies at reset
    active: np.ndarray  # [N] bool
    consumer_pos: np.ndarray  # [M, n]
    radius: np.ndarray  # [M]
    demand: np.ndarray  # [M, K] outstanding demand de(t)
    demand0: np.ndarray  # [M, K] initial demand de0
    kind_mode: np.ndarray  # [K] 0 instantaneous, 1 persistent
    S: np.ndarray  # [N, N] left-normalized adjacency
    assignment: np.ndarray  # [N] consumer of Eq. QP (-1: none)
    step: int
    max_steps: int
    demand_satisfied: float  # fraction of the initial demand met so far
    qmax: float  # quantity drawn as a full bar (largest demand / supply of the config)

    @staticmethod
    def from_env(env: ResourceEnv, env_index: int = 0) -> Snapshot:
        """Copy environment ``env_index`` of ``env`` (any device / dtype)."""
        if not 0 <= env_index < env.B:
            raise ValueError(
                f"env_index={env_index} is invalid: accepted values are in [0, {env.B})"
            )
        i, c = env_index, env.cfg

        def np_(t: torch.Tensor) -> np.ndarray:
            return t[i].detach().cpu().numpy().copy()

        S = support_matrix(env.pos[i : i + 1], c.comm_radius, env.active[i : i + 1])[0]
        return Snapshot(
            agent_pos=np_(env.pos),
            supply=np_(env.supply),
            supply0=np_(env.supply0),
            active=np_(env.active).astype(bool),
            consumer_pos=np_(env.consumer_pos),
            radius=np_(env.radius),
            demand=np_(env.outstanding),
            demand0=np_(env.demand0),
            kind_mode=env.kind_mode.detach().cpu().numpy().copy(),
            S=S.detach().cpu().numpy().copy(),
            assignment=np_(env.assignment),
            step=int(env.steps[i]),
            max_steps=c.max_steps,
            demand_satisfied=float(env.demand_satisfied()[i]),
            qmax=float(max(c.demand_range[1], c.supply_range[1])),
        )


def _kind_color(k: int) -> str:
    return KIND_COLORS[k % len(KIND_COLORS)]


def _bars(
    ax: Axes,
    x0: float,
    y0: float,
    full: np.ndarray,
    now: np.ndarray,
    kinds: np.ndarray,
    modes: np.ndarray,
    width: float,
    height: float,
) -> None:
    """Bars for ``kinds`` from ``(x0, y0)`` rightwards: outline ``full``, filled ``now``
    (both already divided by ``qmax``), hatched for persistent kinds."""
    for j, k in enumerate(kinds):
        x, col = x0 + j * width, _kind_color(int(k))
        hatch = "////" if modes[k] == PERSISTENT else None
        h_full, h_now = height * min(full[k], 1.0), height * min(now[k], 1.0)
        ax.add_patch(
            Rectangle(
                (x, y0),
                width,
                h_now,
                facecolor=col,
                edgecolor="white",
                hatch=hatch,
                lw=0.0,
                alpha=0.9,
                zorder=4,
            )
        )
        ax.add_patch(
            Rectangle((x, y0), width, h_full, facecolor="none", edgecolor=col, lw=0.9, zorder=5)
        )


def draw(ax: Axes, snap: Snapshot, show_assignment: bool = True, legend: bool = True) -> None:
    """Paint ``snap`` on ``ax`` (the arena ``[-1, 1]^2``, x-y projection in 3-D)."""
    p, d = snap.agent_pos[:, :2], snap.consumer_pos[:, :2]
    q = max(snap.qmax, 1e-12)
    _arena(ax)
    _links(ax, snap, p)
    _consumers(ax, snap, d, q)
    main = np.argmax(snap.supply0, axis=1)  # kind each agent carries most of
    if show_assignment:
        _assignment(ax, snap, p, d, main)
    _agents(ax, snap, p, q, main)
    ax.set_title(
        f"step {snap.step}/{snap.max_steps}    demand satisfied {100 * snap.demand_satisfied:.1f}%",
        fontsize=10,
    )
    if legend:
        _legend(ax, snap.kind_mode, snap.supply.shape[1])


def _arena(ax: Axes) -> None:
    ax.set_xlim(-1.04, 1.04)
    ax.set_ylim(-1.04, 1.04)
    ax.set_aspect("equal")
    ax.set_xticks([-1, 0, 1])
    ax.set_yticks([-1, 0, 1])
    ax.tick_params(labelsize=7, length=2)
    ax.add_patch(
        Rectangle((-1, -1), 2, 2, facecolor="#fafafa", edgecolor="#555555", lw=1.0, zorder=0)
    )


def _links(ax: Axes, snap: Snapshot, p: np.ndarray) -> None:
    # Communication links S_ij > 0 (undirected for the picture).
    link = (snap.S > 0) | (snap.S.T > 0)
    ii, jj = np.nonzero(np.triu(link, k=1))
    if len(ii):
        segs = np.stack([p[ii], p[jj]], axis=1)
        ax.add_collection(
            LineCollection(segs, colors="#b0b0b0", linewidths=0.5, alpha=0.7, zorder=1)
        )


def _consumers(ax: Axes, snap: Snapshot, d: np.ndarray, q: float) -> None:
    # Consumers: interaction area, centre, demand bars (outline de0, filled de(t)).
    bar_w, bar_h = 0.035, 0.22
    for m in range(len(d)):
        area = Circle(d[m], snap.radius[m], fc=to_rgba(CONSUMER_COLOR, 0.08), zorder=1)
        area.set(edgecolor=CONSUMER_COLOR, lw=0.8, ls="--")
        ax.add_patch(area)
        kinds = np.nonzero(snap.demand0[m] > 0)[0]
        # Demand bars left of the centre (agents' bars go right), unless at the left wall.
        x0 = d[m, 0] - snap.radius[m] * 0.75 - len(kinds) * bar_w
        if x0 < -1.02:
            x0 = d[m, 0] + snap.radius[m] * 0.75
        _bars(
            ax,
            x0,
            d[m, 1] + 0.02,
            snap.demand0[m] / q,
            snap.demand[m] / q,
            kinds,
            snap.kind_mode,
            bar_w,
            bar_h,
        )
        ax.text(
            d[m, 0],
            d[m, 1] - 0.045,
            f"c{m}",
            ha="center",
            va="top",
            fontsize=7,
            color=CONSUMER_COLOR,
            zorder=6,
        )
    ax.scatter(
        d[:, 0],
        d[:, 1],
        s=40,
        c=CONSUMER_COLOR,
        marker="o",
        edgecolors="white",
        linewidths=0.6,
        zorder=6,
    )


def _assignment(ax: Axes, snap: Snapshot, p: np.ndarray, d: np.ndarray, main: np.ndarray) -> None:
    # Assignment: faint dotted line agent -> its consumer.
    ok = np.nonzero(snap.active & (snap.assignment >= 0))[0]
    segs = np.stack([p[ok], d[snap.assignment[ok]]], axis=1)
    cols = [to_rgba(_kind_color(int(main[i])), 0.45) for i in ok]
    ax.add_collection(LineCollection(segs, colors=cols, linestyles=":", linewidths=0.8, zorder=2))


def _agents(ax: Axes, snap: Snapshot, p: np.ndarray, q: float, main: np.ndarray) -> None:
    N = snap.supply.shape[0]
    # Agents: dot in the main kind's colour, supply bars per carried kind; disabled greyed.
    cols = [_kind_color(int(k)) if a else DISABLED_COLOR for k, a in zip(main, snap.active)]
    ax.scatter(p[:, 0], p[:, 1], s=36, c=cols, edgecolors="black", linewidths=0.5, zorder=7)
    off = ~snap.active
    if off.any():
        ax.scatter(p[off, 0], p[off, 1], s=60, c="black", marker="x", linewidths=1.2, zorder=8)
    # Agents closer than 0.03 share a spot: their bars go side by side, with a count.
    slot = np.zeros(N, dtype=int)
    for i in range(1, N):
        slot[i] = int((np.linalg.norm(p[:i] - p[i], axis=-1) < 0.03).sum())
    for i in range(N):
        if slot[i] == 0 and (k := int((np.linalg.norm(p - p[i], axis=-1) < 0.03).sum())) > 1:
            ax.text(
                p[i, 0], p[i, 1] + 0.035, f"×{k}", ha="center", va="bottom", fontsize=7, zorder=8
            )
        kinds = np.nonzero(snap.supply0[i] > 0)[0]
        if len(kinds) and snap.active[i]:
            w = 0.02
            step = (len(kinds) * w + 0.008) * slot[i]
            x0 = p[i, 0] + 0.03 + step
            if x0 + len(kinds) * w > 1.03:  # near the right wall: bars on the left side
                x0 = p[i, 0] - 0.03 - step - len(kinds) * w
            _bars(
                ax,
                x0,
                p[i, 1] - 0.02,
                snap.supply0[i] / q,
                snap.supply[i] / q,
                kinds,
                snap.kind_mode,
                w,
                0.09,
            )


def _legend(ax: Axes, kind_mode: np.ndarray, K: int) -> None:
    hs: list = [
        Patch(
            facecolor=_kind_color(k),
            hatch="////" if kind_mode[k] == PERSISTENT else None,
            edgecolor="white",
            label=f"kind {k} ({'persistent' if kind_mode[k] == PERSISTENT else 'instant.'})",
        )
        for k in range(K)
    ]
    hs += [
        Line2D([], [], marker="o", ls="none", color=CONSUMER_COLOR, label="consumer / area"),
        Line2D([], [], color="#b0b0b0", lw=1.0, label="comm. link"),
        Line2D([], [], color="#666666", lw=1.0, ls=":", label="assignment"),
        Line2D([], [], marker="x", ls="none", color="black", label="disabled agent"),
        Patch(
            facecolor="#c8c8c8",
            edgecolor="#333333",
            label="bars: filled now,\noutline at reset",
        ),
    ]
    ax.legend(
        handles=hs,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=7,
        frameon=False,
        borderaxespad=0.0,
    )


def render_frame(
    snap: Snapshot, dpi: int = 100, size: tuple[float, float] = (7.2, 5.6)
) -> np.ndarray:
    """The picture of ``snap`` as an RGB array ``[H, W, 3]`` uint8 (``H, W = size * dpi``)."""
    fig = Figure(figsize=size, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.05, 0.05, 0.69, 0.88))
    draw(ax, snap)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def check_animation_path(path: str | os.PathLike) -> str:
    """The lower-case suffix of an animation path, after checking it can be written: one of
    ``SUFFIXES``, and ``.mp4`` only where imageio-ffmpeg (the ``lgtc[mp4]`` extra) is there."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"path suffix {suffix!r} is invalid: accepted values are {SUFFIXES}")
    if suffix == ".mp4":
        require_extra("imageio_ffmpeg", "mp4", "writing .mp4 (a .gif needs nothing more)")
    return suffix


def write_episode(
    snapshots: Sequence[Snapshot],
    path: str | os.PathLike,
    fps: int = 10,
    dpi: int = 100,
    on_frame: Callable[[int], None] | None = None,
) -> Path:
    """Render ``snapshots`` and write them as an animation; the format is the suffix of
    ``path`` (``.gif``: Pillow, looping; ``.mp4``: H.264 through imageio-ffmpeg, the
    ``lgtc[mp4]`` extra). ``on_frame(k)`` is called after frame ``k`` is rendered.

    Written atomically: to a temporary file in the same directory, then ``os.replace``.
    """
    path = Path(path)
    suffix = check_animation_path(path)
    if not snapshots:
        raise ValueError("snapshots is empty: need at least one frame")
    if not (isinstance(fps, int) and fps > 0):
        raise ValueError(f"fps={fps!r} is invalid: accepted values are integers > 0")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:

        def frames():
            for k, s in enumerate(snapshots):
                fr = render_frame(s, dpi=dpi)
                if on_frame is not None:
                    on_frame(k)
                yield fr

        frames = frames()
        (_write_gif if suffix == ".gif" else _write_mp4)(frames, tmp, fps)
        publish(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _write_gif(frames, tmp: str, fps: int) -> None:
    import imageio.v3 as iio

    with iio.imopen(tmp, "w", plugin="pillow", extension=".gif") as f:
        for fr in frames:
            f.write(fr, is_batch=False, duration=round(1000 / fps), loop=0)


def _write_mp4(frames, tmp: str, fps: int) -> None:
    import imageio_ffmpeg

    writer = None
    try:
        for fr in frames:
            if writer is None:
                h, w = fr.shape[:2]
                writer = imageio_ffmpeg.write_frames(
                    tmp,
                    (w, h),
                    fps=fps,
                    codec="libx264",
                    pix_fmt_out="yuv420p",
                    macro_block_size=16,
                    quality=6,
                    output_params=["-y"],
                )
                writer.send(None)
            writer.send(np.ascontiguousarray(fr))
    finally:
        if writer is not None:
            writer.close()
