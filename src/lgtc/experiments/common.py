"""Shared pieces of the paper's experiments: a value-network state tracker, a recorded
episode (``record``: one ``run_episodes`` episode with an ``on_step`` recorder), JSON and
snapshot (de)serialization.

Results are JSON files written atomically (``write_json``); every figure is redrawn from them
alone, so a plotting function never needs the checkpoint or a rerun.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lgtc.checkpoint import atomic_write_text
from lgtc.env import SATISFIED_TOL, EnvConfig, Obs, Policy, ResourceEnv
from lgtc.env.delivery import at_consumer
from lgtc.env.graph import pairwise_dist
from lgtc.env.render import Snapshot
from lgtc.env.scenario import Scene
from lgtc.eval.policy import NetPolicy, step_state
from lgtc.eval.rollout import Step, run_episodes
from lgtc.models import LGTCNet


# ---------------------------------------------------------------------- state trackers
class StateTracker:
    """Runs a network on the same observations as the policy, carrying its recurrent state
    ``x`` like ``NetPolicy`` does (reset where ``env.steps == 0``). Call it with
    ``(env, obs)`` before ``env.step``; ``x`` then holds the state after that observation."""

    def __init__(self, net: LGTCNet) -> None:
        self.net = net.eval()
        self.x: torch.Tensor | None = None
        self.out: Any = None

    @torch.no_grad()
    def __call__(self, env: ResourceEnv, obs: Obs) -> None:
        self.out, self.x, _ = step_state(self.net, self.x, env, obs)


class PolicyStateView:
    """The recurrent state of a ``NetPolicy`` seen as a tracker (no extra forward pass): call
    it after the policy has acted on ``obs``; ``x`` is then the policy's state."""

    def __init__(self, policy: NetPolicy) -> None:
        self.policy = policy

    def __call__(self, env: ResourceEnv, obs: Obs) -> None:
        return None

    @property
    def x(self) -> torch.Tensor | None:
        return self.policy.x


Tracker = StateTracker | PolicyStateView


# ---------------------------------------------------------------------- recorded episodes
def agents_at(env: ResourceEnv) -> torch.Tensor:
    """``[B, N, M]`` bool: active agent i is at consumer m now (the env's ``at_consumer``)."""
    return at_consumer(pairwise_dist(env.pos, env.consumer_pos), env.radius, env.active)


def coverage(env: ResourceEnv, at: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(needs [B, M], covered [B, M])`` now: the consumer still has demand to allocate
    (``env.requirement()``: open instantaneous demand or any persistent demand), and an active
    agent is at it (inside its area; the nearest area where areas overlap). ``at``:
    ``agents_at(env)`` if the caller has it."""
    needs = (env.requirement() > SATISFIED_TOL).any(-1)
    at = agents_at(env) if at is None else at
    return needs, at.any(1)


def served(env: ResourceEnv, at: torch.Tensor | None = None) -> torch.Tensor:
    """``[B, M]``: an active agent is at the consumer (``coverage``'s rule) *and carries a kind
    it still requires* (supply left of a kind of ``env.requirement()``): covered by an agent that
    serves it, not by one parked there with nothing it wants. ``at``: as in ``coverage``."""
    at = agents_at(env) if at is None else at  # [B, N, M]
    carries = env.supply > SATISFIED_TOL  # [B, N, K]
    wants = env.requirement() > SATISFIED_TOL  # [B, M, K]
    useful = (carries.unsqueeze(2) & wants.unsqueeze(1)).any(-1)  # [B, N, M]
    return (at & useful).any(1)


@dataclass
class Trace:
    """What :func:`record` saw in its one environment, one row per step ``k`` (after it)."""

    reward: np.ndarray  # [T, N]
    pos: np.ndarray  # [T, N, n]
    active: np.ndarray  # [T, N] bool
    needs: np.ndarray  # [T, M] bool
    covered: np.ndarray  # [T, M] bool
    assignment: np.ndarray  # [T, N] Eq. QP assignment after the step
    demand_satisfied: np.ndarray  # [T]
    collisions: np.ndarray  # [T]
    states: dict[str, np.ndarray]  # name -> [T, N, F] state after observing step k's input
    snapshots: dict[int, Snapshot]  # env.steps -> picture
    consumer_pos: np.ndarray  # [M, n] (fixed over the episode)
    consumer_radius: np.ndarray  # [M]
    demand0: np.ndarray  # [M, K] initial demand

    @property
    def all_covered(self) -> np.ndarray:
        """``[T]`` bool: every consumer with outstanding demand had an active agent at it."""
        return (self.covered | ~self.needs).all(-1)


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().copy()


def record(
    env_cfg: EnvConfig,
    policy: Policy,
    steps: int,
    seed: int = 0,
    scene: Scene | None = None,
    trackers: dict[str, Tracker] | None = None,
    snapshot_steps: Iterable[int] = (),
) -> Trace:
    """One episode of ``steps`` steps (``run_episodes`` with one environment seeded ``seed``,
    started from ``scene`` if given), recorded. ``trackers`` run on the same observations
    after the policy, before each step; their states are recorded. ``snapshot_steps``: values
    of ``env.steps`` at which a :class:`Snapshot` is taken (before that step; ``steps`` itself
    for the last state)."""
    trackers = trackers or {}
    snap_at = set(snapshot_steps)
    rows: dict[str, list] = {k: [] for k in ("r", "p", "a", "n", "c", "as", "ds", "co")}
    states: dict[str, list] = {k: [] for k in trackers}
    snaps: dict[int, Snapshot] = {}
    static: dict[str, np.ndarray] = {}

    def tracked(env: ResourceEnv, obs: Obs) -> torch.Tensor:
        action = policy(env, obs)
        for tr in trackers.values():
            tr(env, obs)
        return action

    def on_reset(env: ResourceEnv) -> None:
        if scene is not None:
            env.set_scene(scene)
        static.update(cpos=_np(env.consumer_pos[0]), rad=_np(env.radius[0]),
                      dem=_np(env.demand0[0]))  # fmt: skip
        if 0 in snap_at:
            snaps[0] = Snapshot.from_env(env, 0)

    def on_step(s: Step) -> None:
        env = s.env
        for name, tr in trackers.items():
            assert tr.x is not None
            states[name].append(tr.x[0].double().cpu().numpy().copy())
        needs, cov = coverage(env)
        for key, val in (
            ("r", s.reward[0]), ("p", env.pos[0]), ("a", env.active[0]), ("n", needs[0]),
            ("c", cov[0]), ("as", env.assignment[0]), ("ds", s.info["demand_satisfied"][0]),
            ("co", s.info["collisions"][0]),
        ):  # fmt: skip
            rows[key].append(_np(val))
        if int(env.steps[0]) in snap_at:
            snaps[int(env.steps[0])] = Snapshot.from_env(env, 0)

    run_episodes(env_cfg, tracked, 1, seed, 1, steps=steps, on_reset=on_reset, on_step=on_step)
    return Trace(
        reward=np.asarray(rows["r"], dtype=np.float64),
        pos=np.asarray(rows["p"], dtype=np.float64),
        active=np.asarray(rows["a"], dtype=bool),
        needs=np.asarray(rows["n"], dtype=bool),
        covered=np.asarray(rows["c"], dtype=bool),
        assignment=np.asarray(rows["as"], dtype=np.int64),
        demand_satisfied=np.asarray(rows["ds"], dtype=np.float64),
        collisions=np.asarray(rows["co"], dtype=np.int64),
        states={k: np.asarray(v, dtype=np.float64) for k, v in states.items()},
        snapshots=snaps,
        consumer_pos=static["cpos"].astype(np.float64),
        consumer_radius=static["rad"].astype(np.float64),
        demand0=static["dem"].astype(np.float64),
    )


# ---------------------------------------------------------------------- JSON
def jsonable(obj: Any) -> Any:
    """Nested lists / dicts of plain numbers: numpy and torch values converted, NaN and
    infinities become None (strict JSON)."""
    if isinstance(obj, torch.Tensor):
        obj = obj.detach().cpu().numpy()
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as strict JSON, atomically (temp file, then rename)."""
    atomic_write_text(path, json.dumps(jsonable(obj), indent=1, allow_nan=False) + "\n")
    return Path(path)


def read_json(path: str | Path, experiment: str | None = None) -> dict:
    """Read a results file; with ``experiment``, check its ``"experiment"`` field."""
    data = json.loads(Path(path).read_text())
    if experiment is not None and data.get("experiment") != experiment:
        raise ValueError(
            f"{path} holds experiment={data.get('experiment')!r}, expected {experiment!r}"
        )
    return data


def nan_array(values: Any) -> np.ndarray:
    """A float array from JSON lists where None stands for NaN."""
    return np.array(
        [[np.nan if v is None else v for v in row] for row in values]
        if values and isinstance(values[0], list)
        else [np.nan if v is None else v for v in values],
        dtype=np.float64,
    )


_SNAP_TYPES = {"active": bool, "assignment": np.int64, "kind_mode": np.int64}


def snapshot_to_dict(s: Snapshot) -> dict:
    """A JSON-able copy of a :class:`Snapshot`."""
    return {f.name: jsonable(getattr(s, f.name)) for f in fields(s)}


def snapshot_from_dict(d: dict) -> Snapshot:
    """The :class:`Snapshot` of ``snapshot_to_dict`` (arrays restored with their dtypes)."""
    kw: dict[str, Any] = {}
    for f in fields(Snapshot):
        v = d[f.name]
        if isinstance(v, list):
            kw[f.name] = np.asarray(v, dtype=_SNAP_TYPES.get(f.name, np.float64))
        else:
            kw[f.name] = v
    return Snapshot(**kw)


def mean_std(values: Iterable[float]) -> tuple[float, float]:
    """Mean and population std of finite values (NaN, NaN if none)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std())
