"""The centralized expert (paper §IV, docs/semantics.md §4): the upper reference of every
evaluation.

With full information it

1. uses the optimal assignment of Eq. QP that the env keeps in ``env.assignment`` (the env
   re-solves it at reset and on every assignment event: an instantaneous delivery, a
   discharge, a disabled agent -- so the expert re-plans on every event);
2. gives every agent a parking slot inside its consumer's area (``lgtc.control.slots``: the
   agents sent to one consumer sit inside its radius while keeping the safety distance),
   re-matched whenever the assignment changes;
3. drives it there with ``u_ref = gain (slot - p)`` saturated radially at ``v_max``
   (``gain * dt <= 1``: no overshoot, so it stops inside the area), plus a small
   "keep right" bias while another agent is ahead on the way, which breaks the symmetric
   deadlocks of head-on encounters (paper-free detail, ``deadlock_bias = 0`` disables it);
4. if ``avoid``, corrects all commands at once with the joint CBF-QP of
   ``lgtc.control.joint_qp`` (one QP per environment per step, only when ``u_ref`` violates
   a pair constraint). Its safety distance ``d_s`` exceeds the env's ``collision_eps``, and
   with ``gamma dt <= 1`` the discrete-time guarantee of ``lgtc.control.common`` holds.

Disabled agents get zero action; outputs satisfy ``|u|_2 <= v_max``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import qpsolvers
import torch

from lgtc.control.common import is_number, pruning_radius, require, speed_polytope
from lgtc.control.joint_qp import JointQP
from lgtc.control.slots import assign_slots
from lgtc.env.config import EnvConfig
from lgtc.env.core import ResourceEnv
from lgtc.env.obs import Obs

SOLVERS = ("daqp", "osqp")


@dataclass(frozen=True)
class ExpertConfig:
    """The centralized expert's controller and avoidance settings."""

    gain: float = 10.0
    """Proportional gain (1/s) towards the slot; gain * dt <= 1 (no overshoot)."""
    safe_distance: float = 0.11
    """d_s of the pairwise CBF; must exceed the env's collision_eps."""
    gamma: float = 10.0
    """CBF gain (1/s); 0 < gamma * dt <= 1 for the discrete-time guarantee."""
    slot_spacing: float = 0.12
    """Distance between neighbouring parking slots at a consumer (>= safe_distance)."""
    slot_margin: float = 0.01
    """Slots lie within R - slot_margin of the consumer centre."""
    polytope_sides: int = 16
    """Sides of the inner polygon approximating |u|_2 <= v_max in the QP (2-D; 3-D uses 26)."""
    deadlock_bias: float = 0.3
    """Keep-right bias, as a fraction of v_max, while an agent is ahead on the way (0: off)."""
    bias_radius: float = 0.3
    """Distance within which an agent ahead triggers the keep-right bias."""
    solver: str = "daqp"
    """QP solver used through qpsolvers: 'daqp' (exact dense active set) or 'osqp'."""
    slack_weight: float = 1e4
    """Penalty of the pair slacks in the fallback QP used only when the QP is infeasible."""

    def __post_init__(self) -> None:
        for name in (
            "gain",
            "safe_distance",
            "gamma",
            "slot_spacing",
            "slack_weight",
        ):
            v = getattr(self, name)
            require(is_number(v) and v > 0, f"ExpertConfig.{name}", "a finite number > 0", v)
        for name in ("slot_margin", "deadlock_bias", "bias_radius"):
            v = getattr(self, name)
            require(is_number(v) and v >= 0, f"ExpertConfig.{name}", "a finite number >= 0", v)
        require(
            self.slot_spacing >= self.safe_distance,
            "ExpertConfig.slot_spacing",
            f">= safe_distance={self.safe_distance}",
            self.slot_spacing,
        )
        require(
            isinstance(self.polytope_sides, int) and self.polytope_sides >= 4,
            "ExpertConfig.polytope_sides",
            "an integer >= 4",
            self.polytope_sides,
        )
        require(self.solver in SOLVERS, "ExpertConfig.solver", f"one of {SOLVERS}", self.solver)
        require(
            self.solver in qpsolvers.available_solvers,
            "ExpertConfig.solver",
            f"an installed solver among {sorted(set(SOLVERS) & set(qpsolvers.available_solvers))}",
            self.solver,
        )


class Expert:
    """Centralized expert, batched over the env's ``B`` environments.

    ``act(env) -> actions[B, N, n]`` reads the env's full state; the instance is also a
    policy ``(env, obs) -> actions``. It caches the slots of the last env it saw and
    re-matches them for the environments whose assignment changed or that were reset.
    """

    def __init__(
        self, env_cfg: EnvConfig, avoid: bool = True, cfg: ExpertConfig | None = None
    ) -> None:
        self.env_cfg, self.avoid = env_cfg, bool(avoid)
        self.cfg = c = cfg if cfg is not None else ExpertConfig()
        require(isinstance(c, ExpertConfig), "cfg", "an ExpertConfig or None", c)
        dt = env_cfg.dt
        require(
            c.gain * dt <= 1, "ExpertConfig.gain", f"a number in (0, 1/dt = {1 / dt:g}]", c.gain
        )
        require(
            c.gamma * dt <= 1, "ExpertConfig.gamma", f"a number in (0, 1/dt = {1 / dt:g}]", c.gamma
        )
        require(
            c.safe_distance > env_cfg.collision_eps,
            "ExpertConfig.safe_distance",
            f"a number > the env's collision_eps={env_cfg.collision_eps}",
            c.safe_distance,
        )
        dirs, bound = speed_polytope(env_cfg.dim, env_cfg.v_max, c.polytope_sides)
        self.qp = JointQP(
            safe_distance=c.safe_distance,
            gamma=c.gamma,
            v_max=env_cfg.v_max,
            dt=dt,
            prune_radius=pruning_radius(c.gamma, env_cfg.v_max, c.safe_distance),
            poly_dirs=dirs.numpy(),
            poly_bound=bound,
            solver=c.solver,
            slack_weight=c.slack_weight,
        )
        self._env_id: int | None = None
        self._assign: np.ndarray | None = None  # [B, N] assignment the slots were made for
        self._slots: np.ndarray | None = None  # [B, N, n]
        self._events: tuple[torch.Tensor, ...] | None = None  # what triggers a re-solve

    def __call__(self, env: ResourceEnv, obs: Obs | None = None) -> torch.Tensor:
        return self.act(env)

    # ------------------------------------------------------------------ assignment
    def assignment(self, env: ResourceEnv) -> torch.Tensor:
        """The consumer of each agent ``[B, N]`` long (-1: none): the env's optimal Eq. QP
        assignment, which the env re-solves on every assignment event (reset, delivery, drain,
        disabled agent)."""
        return env.assignment

    # ------------------------------------------------------------------ slots
    def slots(self, env: ResourceEnv) -> np.ndarray:
        """Slot positions ``[B, N, n]`` (an unassigned or disabled agent: its own position)."""
        a = self.assignment(env).cpu().numpy()
        act = env.active.cpu().numpy()
        a = np.where(act, a, -1)
        fresh = self._env_id != id(env) or self._assign is None or self._assign.shape != a.shape
        if fresh:
            self._env_id, self._slots = id(env), np.zeros((*a.shape, self.env_cfg.dim))
            redo = np.ones(a.shape[0], dtype=bool)
        else:
            redo = (a != self._assign).any(1) | (env.steps.cpu().numpy() == 0)
        if redo.any():
            pos = env.pos.detach().cpu().double().numpy()
            cpos = env.consumer_pos.detach().cpu().double().numpy()
            rad = env.radius.detach().cpu().double().numpy()
            useful = (env.supply.detach().cpu().double().numpy() > 0).any(-1)  # [B, N]
            c = self.cfg
            for b in np.nonzero(redo)[0]:
                self._slots[b] = pos[b]
                for m in np.unique(a[b][a[b] >= 0]):
                    idx = np.nonzero(a[b] == m)[0]
                    self._slots[b, idx] = assign_slots(
                        pos[b, idx],
                        cpos[b, m],
                        rad[b, m],
                        useful[b, idx],
                        c.slot_spacing,
                        c.slot_margin,
                    )
        self._assign = a.copy()
        return self._slots

    # ------------------------------------------------------------------ control
    def reference(self, env: ResourceEnv) -> np.ndarray:
        """Nominal commands ``[B, N, n]``: saturated P control to the slot plus keep-right."""
        c, vmax = self.cfg, self.env_cfg.v_max
        pos = env.pos.detach().cpu().double().numpy()
        act = env.active.cpu().numpy()
        err = self.slots(env) - pos
        u = _saturate(c.gain * err, vmax)
        if c.deadlock_bias > 0:
            u = _saturate(u + self._keep_right(pos, u, err, act), vmax)
        return u * act[..., None]

    def _keep_right(
        self, pos: np.ndarray, u: np.ndarray, err: np.ndarray, act: np.ndarray
    ) -> np.ndarray:
        """Bias ``[B, N, n]`` to the right of the heading while an agent is ahead."""
        c = self.cfg
        speed = np.linalg.norm(u, axis=-1, keepdims=True)
        head = u / np.maximum(speed, 1e-12)  # [B, N, n]
        travelling = np.linalg.norm(err, axis=-1) > c.slot_spacing  # [B, N]
        rel = pos[:, None, :, :] - pos[:, :, None, :]  # [B, i, j, n]: p_j - p_i
        dist = np.linalg.norm(rel, axis=-1)
        ahead = (rel * head[:, :, None, :]).sum(-1) > 0.5 * dist
        near = (dist < c.bias_radius) & (dist > 0) & act[:, None, :] & act[:, :, None]
        w = np.clip((1 - dist / max(c.bias_radius, 1e-12)) * (ahead & near), 0, None).sum(-1)
        right = np.zeros_like(head)
        right[..., 0], right[..., 1] = head[..., 1], -head[..., 0]
        gain = c.deadlock_bias * self.env_cfg.v_max * np.minimum(w, 1.0) * travelling
        return gain[..., None] * right

    def act(self, env: ResourceEnv) -> torch.Tensor:
        """Actions ``[B, N, n]`` (env dtype and device) for the env's current state."""
        if env.cfg.dim != self.env_cfg.dim or env.cfg.n_agents != self.env_cfg.n_agents:
            raise ValueError(
                f"env has dim={env.cfg.dim}, n_agents={env.cfg.n_agents}: the expert was built "
                f"for dim={self.env_cfg.dim}, n_agents={self.env_cfg.n_agents}"
            )
        u = self.reference(env)
        if self.avoid:
            pos = env.pos.detach().cpu().double().numpy()
            act = env.active.cpu().numpy()
            u = self.qp.solve_batch(pos, u, act)  # JointQP.solve of each env, bit for bit
        u = _saturate(u, self.env_cfg.v_max) * env.active.cpu().numpy()[..., None]
        return torch.from_numpy(u).to(device=env.device, dtype=env.dtype)


def _saturate(u: np.ndarray, v_max: float) -> np.ndarray:
    speed = np.linalg.norm(u, axis=-1, keepdims=True)
    return u * (v_max / np.maximum(speed, v_max))
