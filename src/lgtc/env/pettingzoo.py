"""PettingZoo ``ParallelEnv`` view of ONE resource-allocation environment (docs/semantics.md §1-2).

``ResourceParallelEnv`` wraps a :class:`~lgtc.env.core.ResourceEnv` with ``batch_size=1``
and exposes each agent's observation as a float32 numpy vector: the flat observation of
:func:`~lgtc.env.obs.flatten_obs` followed by the agent's row of the communication graph's
support ``S`` (its neighbours, docs/semantics.md §1), so that the paper's policy can be run
from the agents' observations alone (:func:`team_obs` rebuilds the batched ``Obs``).
Velocities are ``Box`` actions, and the reward terms of docs/semantics.md §2 are in
``infos`` (the same keys after ``reset``, with zero terms). Agents are named ``"agent_0" ..
"agent_{N-1}"`` (index ``i`` is row ``i`` of the batched tensors).

Episode end and disabled agents:

- ``terminations`` are False, except for an agent disabled in the discharging variant
  (its critical supply reached zero: the drone landed). That agent gets ``terminated=True``
  on the step it is disabled, with that step's reward (zero if it was disabled before
  moving, see ``ResourceEnv.step``), and is then removed from ``agents``: it is out of the
  game for good (the environment keeps it still and out of the graph).
- At ``max_steps`` every remaining agent gets ``truncated=True`` (a time limit, not a
  termination) and ``agents`` becomes empty, per the PettingZoo parallel API.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch

try:
    import gymnasium
    from pettingzoo import ParallelEnv
except ImportError as e:
    raise ImportError(
        f"lgtc.env.pettingzoo needs PettingZoo: pip install 'lgtc[pettingzoo]' ({e})"
    ) from e

from lgtc.env.config import EnvConfig
from lgtc.env.core import ResourceEnv, radial_clip
from lgtc.env.obs import Obs, flatten_obs
from lgtc.env.rewards import TERMS


def _bounds(cfg: EnvConfig) -> tuple[dict[str, tuple[float, float]], float]:
    """Per-quantity ``(low, high)`` of the observation, and the largest quantity."""
    r_hi = cfg.consumer_radius if cfg.consumer_radius_max is None else cfg.consumer_radius_max
    return {
        "pos": (-1.0, 1.0),
        "supply": (0.0, float(cfg.supply_range[1])),
        "demand": (0.0, float(cfg.demand_range[1])),
        "radius": (float(cfg.consumer_radius), float(r_hi)),
        "mode": (0.0, 1.0),
        "flag": (0.0, 1.0),
        "weight": (0.0, 1.0),
    }, max(cfg.supply_range[1], cfg.demand_range[1])


def _box(parts: list[tuple[str, int]], b: dict[str, tuple[float, float]]) -> gymnasium.spaces.Box:
    low = np.concatenate([np.full(k, b[name][0], dtype=np.float32) for name, k in parts])
    high = np.concatenate([np.full(k, b[name][1], dtype=np.float32) for name, k in parts])
    return gymnasium.spaces.Box(low=low, high=high, dtype=np.float32)


def obs_size(cfg: EnvConfig) -> int:
    """Length of one agent's PettingZoo observation: ``obs_dim + N``."""
    return cfg.obs_dim + cfg.n_agents


def observation_box(cfg: EnvConfig) -> gymnasium.spaces.Box:
    """The ``Box`` of one agent's observation, ``(obs_dim + N,)``, component by component.

    Layout (``flatten_obs``, then ``S_i``): ``p_i`` in ``[-1, 1]^n``; ``so_i`` in
    ``[0, supply_range[1]]^K`` (reset only scales supplies down, and deliveries only lower
    them); per consumer ``d_m`` in ``[-1, 1]^n``, outstanding ``de_m`` in
    ``[0, demand_range[1]]^K``, ``R_m`` in ``[consumer_radius, consumer_radius_max or
    consumer_radius]``; the kinds' modes in ``[0, 1]^K`` (values 0 or 1); the agent's row
    ``S_ij`` of the support ``D^-1 A`` in ``[0, 1]^N`` (``S_ij > 0``: ``j`` is a neighbour; the
    row sums to 1, or is zero for an isolated agent). Scenes loaded with ``set_scene`` outside
    these ranges are not described by this space.
    """
    n, k = cfg.dim, cfg.n_kinds
    parts = [("pos", n), ("supply", k)]
    parts += [("pos", n), ("demand", k), ("radius", 1)] * cfg.n_consumers
    parts += [("mode", k), ("weight", cfg.n_agents)]
    box = _box(parts, _bounds(cfg)[0])
    assert box.shape == (obs_size(cfg),)
    return box


def team_obs(cfg: EnvConfig, observations: dict[str, np.ndarray]) -> Obs:
    """The batched ``Obs`` (``B = 1``) of the live agents' observations, e.g. to run an
    ``lgtc.models.LGTCNet`` on a PettingZoo env: agents absent from ``observations`` (they left
    the game) are inactive, with zero rows and columns in ``S``."""
    N, M, K, n = cfg.n_agents, cfg.n_consumers, cfg.n_kinds, cfg.dim
    x = np.zeros((N, obs_size(cfg)), dtype=np.float32)
    active = np.zeros(N, dtype=bool)
    for a, o in observations.items():
        i = int(a.rsplit("_", 1)[1])
        x[i], active[i] = o, True
    if not active.any():
        raise ValueError("observations is empty: no live agent to build the team's Obs from")
    t = torch.from_numpy(x)
    cons = t[active.argmax(), n + K : n + K + M * (n + K + 1)].reshape(M, n + K + 1)
    S = t[:, cfg.obs_dim :] * torch.from_numpy(active).float()[None, :]
    return Obs(
        agent_pos=t[None, :, :n], agent_supply=t[None, :, n : n + K],
        consumer_pos=cons[None, :, :n], consumer_demand=cons[None, :, n : n + K],
        consumer_radius=cons[None, :, n + K], kind_mode=t[active.argmax(), cfg.obs_dim - K : cfg.obs_dim].long(),
        S=S[None], active=torch.from_numpy(active)[None],
    )  # fmt: skip


def state_box(cfg: EnvConfig) -> gymnasium.spaces.Box:
    """The ``Box`` of the global state of :meth:`ResourceParallelEnv.state`.

    Layout: ``p`` ``(N n)``, ``so`` ``(N K)``, active flags ``(N)`` in ``{0, 1}``, ``d``
    ``(M n)``, outstanding ``de`` ``(M K)``, ``R`` ``(M)``, modes ``(K)``.
    """
    N, M, K, n = cfg.n_agents, cfg.n_consumers, cfg.n_kinds, cfg.dim
    parts = [("pos", N * n), ("supply", N * K), ("flag", N)]
    parts += [("pos", M * n), ("demand", M * K), ("radius", M), ("mode", K)]
    return _box(parts, _bounds(cfg)[0])


class ResourceParallelEnv(ParallelEnv):
    """One :class:`ResourceEnv` as a PettingZoo ``ParallelEnv``.

    Observations: ``float32`` numpy ``(obs_dim + N,)`` per agent (see :func:`observation_box`;
    :func:`team_obs` turns them back into the batched ``Obs`` the models take).
    Actions: a velocity ``u`` of shape ``(n,)`` in ``Box([-v_max, v_max]^n)``. The box's
    corners are faster than ``v_max``, so the wrapper applies the documented rule of
    docs/semantics.md §1: **radial clip** ``u <- u * min(1, v_max / |u|_2)`` (direction
    kept). A NaN or infinite action raises ``ValueError``. Every live agent must be given an
    action; actions for unknown or finished agents raise ``ValueError``.

    ``infos[agent]`` holds each reward term of docs/semantics.md §2 (``"rw_id"``, ... as floats,
    they sum to the reward), ``"assignment"`` (the consumer of Eq. QP used for ``rw_id``; -1 if
    none), ``"active"``, and the team's running ``"demand_satisfied"`` and step ``"collisions"``;
    ``reset`` returns the same keys (reward terms 0, demand satisfied and collisions 0), as
    wrappers that build their specs from the first infos (TorchRL's) need.

    ``render_mode="rgb_array"``: ``render()`` returns an ``[H, W, 3]`` uint8 frame
    (:mod:`lgtc.env.render`).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "lgtc_resource_v0",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
    }

    def __init__(self, cfg: EnvConfig | None = None, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode={render_mode!r} is invalid: accepted values are None, 'rgb_array'"
            )
        self.cfg = cfg if cfg is not None else EnvConfig()
        self.render_mode = render_mode
        self.env = ResourceEnv(self.cfg, batch_size=1, dtype=torch.float32)
        self.possible_agents = [f"agent_{i}" for i in range(self.cfg.n_agents)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        v = float(self.cfg.v_max)
        self.observation_spaces = {a: observation_box(self.cfg) for a in self.possible_agents}
        self.action_spaces = {
            a: gymnasium.spaces.Box(-v, v, shape=(self.cfg.dim,), dtype=np.float32)
            for a in self.possible_agents
        }
        self.state_space = state_box(self.cfg)
        self._flat = np.zeros((self.cfg.n_agents, obs_size(self.cfg)), dtype=np.float32)

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; the same ``seed`` gives the same episode. ``options`` is unused."""
        del options
        obs = self.env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._flat = self._observe(obs)
        zero = {k: 0.0 for k in TERMS}
        infos = {
            a: {**zero, "assignment": int(self.env.assignment[0, i]), "active": True,
                "demand_satisfied": 0.0, "collisions": 0}
            for a, i in self._index.items()
        }  # fmt: skip
        return {a: self._flat[i].copy() for a, i in self._index.items()}, infos

    @staticmethod
    def _observe(obs: Obs) -> np.ndarray:
        """``[N, obs_dim + N]``: each agent's flat observation and its row of ``S``."""
        flat = torch.cat([flatten_obs(obs)[0], obs.S[0].to(obs.agent_pos.dtype)], dim=-1)
        return flat.numpy().astype(np.float32, copy=True)

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Advance by ``dt``. Returns ``(obs, rewards, terminations, truncations, infos)``
        keyed by the agents live before the step; finished agents then leave ``agents``."""
        if not self.agents:
            raise RuntimeError("step() called with no live agents: call reset() first")
        u = self._actions(actions)  # [1, N, n]
        obs, reward, _, truncated, info = self.env.step(u)
        self._flat = self._observe(obs)
        live = self.agents
        trunc = bool(truncated[0])
        disabled = (~self.env.active[0]).tolist()  # live before, disabled now
        terms = {k: info["terms"][k][0].tolist() for k in TERMS}
        rew = reward[0].tolist()
        assign = info["assignment"][0].tolist()
        team = {
            "demand_satisfied": float(info["demand_satisfied"][0]),
            "collisions": int(info["collisions"][0]),
        }
        o, r, te, tr, inf = {}, {}, {}, {}, {}
        for a in live:
            i = self._index[a]
            o[a] = self._flat[i].copy()
            r[a] = float(rew[i])
            te[a] = bool(disabled[i])
            tr[a] = trunc and not te[a]
            inf[a] = {k: float(terms[k][i]) for k in TERMS}
            inf[a].update(assignment=int(assign[i]), active=not te[a], **team)
        self.agents = [a for a in live if not (te[a] or tr[a])]
        return o, r, te, tr, inf

    def _actions(self, actions: dict[str, Any]) -> torch.Tensor:
        """Validate, radially clip and stack the actions into ``[1, N, n]`` (zeros for agents
        that already left the game)."""
        if not isinstance(actions, dict):
            raise TypeError(
                f"actions must be a dict agent -> (n,) array, got {type(actions).__name__}"
            )
        extra = set(actions) - set(self.agents)
        if extra:
            raise ValueError(f"actions given for agents not live: {sorted(extra)}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agents {missing}")
        n = self.cfg.dim
        u = np.zeros((self.cfg.n_agents, n), dtype=np.float64)
        for a, act in actions.items():
            x = np.asarray(act, dtype=np.float64)
            if x.shape != (n,):
                raise ValueError(f"action of {a} has shape {x.shape}: expected ({n},)")
            if not np.isfinite(x).all():
                raise ValueError(f"action of {a} is not finite: {x}")
            u[self._index[a]] = x
        u = radial_clip(torch.from_numpy(u), self.cfg.v_max)  # |u| <= v_max, even for 1e200
        return u.to(torch.float32).unsqueeze(0)

    def state(self) -> np.ndarray:
        """The global state (float32, see :func:`state_box`): all agents and consumers."""
        e = self.env
        parts = [
            e.pos[0],
            e.supply[0],
            e.active[0].float(),
            e.consumer_pos[0],
            e.outstanding[0],
            e.radius[0],
            e.kind_mode.float(),
        ]
        return torch.cat([p.reshape(-1).float() for p in parts]).numpy().astype(np.float32)

    def render(self) -> np.ndarray | None:
        """An RGB frame ``[H, W, 3]`` uint8 of the current state (``render_mode='rgb_array'``)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None: nothing rendered")
            return None
        from lgtc.env.render import Snapshot, render_frame

        return render_frame(Snapshot.from_env(self.env, 0))

    def close(self) -> None:
        pass
