"""TorchRL view of the batched environment: ``ResourceTorchRLEnv``, an ``EnvBase`` whose
TensorDicts follow TorchRL's multi-agent layout (that of its VMAS wrapper). Needs the
``lgtc[torchrl]`` extra.

Layout, batch ``[B]`` (``num_envs``), agents under the group ``"agents"`` (``[B, N]``):

- ``("agents", "observation", k)``: what agent ``i`` observes (docs/semantics.md §1):
  ``agent_pos [B, N, n]``, ``supply [B, N, K]``, every consumer's ``consumer_pos
  [B, N, M, n]``, outstanding ``consumer_demand [B, N, M, K]`` and ``consumer_radius
  [B, N, M]``, the kinds' ``kind_mode [B, N, K]`` (0 instantaneous, 1 persistent), its row of
  the graph support ``neighbours [B, N, N]`` (``S_ij > 0``: ``j`` is a neighbour) and
  ``active [B, N, 1]``; :func:`obs_from_tensordict` turns these back into ``lgtc.env.Obs``;
- ``("agents", "info", term)``: each reward term of docs/semantics.md §2, ``[B, N, 1]``;
- ``("agents", "action")``: velocities ``[B, N, n]`` in ``[-v_max, v_max]``, radially
  clipped to ``|u| <= v_max`` (docs/semantics.md §1), as the PettingZoo wrapper does;
- ``("agents", "reward") [B, N, 1]``; ``done``, ``terminated`` (always False) and
  ``truncated`` ``[B, 1]`` at the root (the episode ends by truncation after ``max_steps``);
- ``demand_satisfied [B, 1]``, the team's running metric (docs/semantics.md §7).

Done environments are reset by the caller (a collector) through ``"_reset"``, which resets
only those (``ResourceEnv.reset_where``); ``set_seed`` reseeds the scene generator.
"""

from __future__ import annotations

import torch

try:
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as e:
    raise ImportError(f"lgtc.env.torchrl needs torchrl: pip install 'lgtc[torchrl]' ({e})") from e

from lgtc.env.config import EnvConfig
from lgtc.env.core import ResourceEnv, radial_clip
from lgtc.env.obs import Obs
from lgtc.env.rewards import TERMS

GROUP = "agents"


def _observation(obs: Obs) -> dict[str, torch.Tensor]:
    B, N, _ = obs.agent_pos.shape
    per_agent = lambda x: x.unsqueeze(1).expand(B, N, *x.shape[1:])  # noqa: E731
    dt = obs.agent_pos.dtype
    return {
        "agent_pos": obs.agent_pos,
        "supply": obs.agent_supply,
        "consumer_pos": per_agent(obs.consumer_pos),
        "consumer_demand": per_agent(obs.consumer_demand),
        "consumer_radius": per_agent(obs.consumer_radius),
        "kind_mode": obs.kind_mode.to(dt).expand(B, N, -1),
        "neighbours": obs.S.to(dt),
        "active": obs.active.unsqueeze(-1),
    }


def obs_from_tensordict(td: TensorDictBase) -> Obs:
    """The ``lgtc.env.Obs`` of a TensorDict of this env (``[B]``; the consumers and modes are
    read from agent 0's row), e.g. to run an ``lgtc.models.LGTCNet`` in a TorchRL module."""
    o = td[GROUP, "observation"]
    return Obs(
        agent_pos=o["agent_pos"], agent_supply=o["supply"], consumer_pos=o["consumer_pos"][:, 0],
        consumer_demand=o["consumer_demand"][:, 0], consumer_radius=o["consumer_radius"][:, 0],
        kind_mode=o["kind_mode"][0, 0].long(), S=o["neighbours"], active=o["active"][..., 0],
    )  # fmt: skip


class ResourceTorchRLEnv(EnvBase):
    """``num_envs`` environments of ``cfg`` (a :class:`ResourceEnv`) as one TorchRL env.

    Args:
        cfg: the task (default ``EnvConfig()``).
        num_envs: B, environments stepped together (the env's ``batch_size``).
        seed: seed of the scene generator (None: 0); ``set_seed`` reseeds it.
        device: torch device of the environment and its TensorDicts.
    """

    def __init__(
        self,
        cfg: EnvConfig | None = None,
        num_envs: int = 1,
        seed: int | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__(batch_size=torch.Size([num_envs]), device=device)
        self.cfg = cfg if cfg is not None else EnvConfig()
        self.env = ResourceEnv(
            self.cfg, batch_size=num_envs, seed=seed, device=device, dtype=torch.float32
        )
        self._make_specs()

    def _make_specs(self) -> None:
        c, B = self.cfg, self.batch_size[0]
        N, M, K, n = c.n_agents, c.n_consumers, c.n_kinds, c.dim
        r_hi = c.consumer_radius if c.consumer_radius_max is None else c.consumer_radius_max
        f32, dev = torch.float32, self.device

        def box(lo: float, hi: float, *shape: int) -> Bounded:
            return Bounded(lo, hi, shape=(B, N, *shape), dtype=f32, device=dev)

        def flag(*shape: int) -> Categorical:
            return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

        observation = Composite(
            agent_pos=box(-1.0, 1.0, n), supply=box(0.0, c.supply_range[1], K),
            consumer_pos=box(-1.0, 1.0, M, n), consumer_demand=box(0.0, c.demand_range[1], M, K),
            consumer_radius=box(c.consumer_radius, r_hi, M), kind_mode=box(0.0, 1.0, K),
            neighbours=box(0.0, 1.0, N), active=flag(B, N, 1), shape=(B, N), device=dev,
        )  # fmt: skip
        info = Composite(
            {k: Unbounded(shape=(B, N, 1), dtype=f32, device=dev) for k in TERMS},
            shape=(B, N),
            device=dev,
        )
        self.full_observation_spec = Composite(
            {GROUP: Composite(observation=observation, info=info, shape=(B, N), device=dev)},
            demand_satisfied=Bounded(0.0, 1.0, shape=(B, 1), dtype=f32, device=dev),
            shape=(B,),
            device=dev,
        )
        self.full_action_spec = Composite(
            {GROUP: Composite(action=box(-c.v_max, c.v_max, n), shape=(B, N), device=dev)},
            shape=(B,),
            device=dev,
        )
        self.full_reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(B, N, 1), dtype=f32, device=dev),
                              shape=(B, N), device=dev)},
            shape=(B,), device=dev,
        )  # fmt: skip
        self.full_done_spec = Composite(
            done=flag(B, 1), terminated=flag(B, 1), truncated=flag(B, 1), shape=(B,), device=dev
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.env.gen.manual_seed(int(seed))

    def _out(
        self,
        obs: Obs,
        terms: dict[str, torch.Tensor],
        satisfied: torch.Tensor,
        reward: torch.Tensor | None = None,
    ) -> dict:
        B, N = self.batch_size[0], self.cfg.n_agents
        agents = {
            "observation": _observation(obs),
            "info": {k: v.to(torch.float32).unsqueeze(-1) for k, v in terms.items()},
        }
        if reward is not None:
            agents["reward"] = reward.to(torch.float32).unsqueeze(-1)
        group = TensorDict(agents, batch_size=(B, N), device=self.device)
        return {GROUP: group, "demand_satisfied": satisfied.to(torch.float32).view(B, 1)}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B, N = self.batch_size[0], self.cfg.n_agents
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None and not bool(mask.all()):
            obs = self.env.reset_where(mask.reshape(B).to(torch.bool))
        else:
            obs = self.env.reset()
        zeros = {k: torch.zeros(B, N, device=self.device) for k in TERMS}
        done = torch.zeros(B, 1, dtype=torch.bool, device=self.device)
        out = self._out(obs, zeros, self.env.demand_satisfied())
        out.update(done=done, terminated=done.clone(), truncated=done.clone())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        u = radial_clip(tensordict[GROUP, "action"].to(torch.float32), self.cfg.v_max)
        obs, reward, terminated, truncated, info = self.env.step(u)
        B = self.batch_size[0]
        out = self._out(obs, info["terms"], info["demand_satisfied"], reward)
        term, trunc = terminated.view(B, 1), truncated.view(B, 1)
        out.update(done=term | trunc, terminated=term, truncated=trunc)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)
