"""The structured observation of the batched environment (docs/semantics.md §1, paper §II).

Agent ``i`` observes only its own position and supply, every consumer's position, radius and
outstanding demand, and the kinds' depletion modes; what it learns of other agents comes only
through ``S`` (its neighbours' messages). ``Obs`` keeps the team's observations together,
batch first, so that a decentralized model can be evaluated for all agents at once.

Where the graph is sparse (a capped degree, ``EnvConfig.comm_max_neighbors``, found on the
grid of cells: ``graph.grid_applies``) the env gives ``S`` as neighbour lists
(``Obs.neighbors``) and ``S`` itself is built from them on its first read, the same tensor bit
for bit: the readers that take the lists (the network, the CBF filter) never form the
``[B, N, N]`` matrix (docs/design.md, "Swarm scale").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace

import torch

from lgtc.env.graph import Neighbors, dense_support


class _Support:
    """The descriptor of ``Obs.S``: the stored matrix, or, where it was given as None with
    neighbour lists, the matrix of the lists (``graph.dense_support``), built on the first
    read and kept. No default: ``S`` must be passed (None only with ``neighbors``)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.key = name  # (the instance's own entry: a data descriptor is read first)

    def __get__(self, obj: Obs | None, owner: type | None = None) -> torch.Tensor:
        if obj is None:
            raise AttributeError("S has no default")  # (a dataclass field without one)
        S = obj.__dict__[self.key]
        if S is None:
            nbr = obj.__dict__.get("neighbors")
            if nbr is None:
                raise ValueError("Obs: S is None and there are no neighbour lists")
            S = dense_support(nbr)
            obj.__dict__[self.key] = S
        return S

    def __set__(self, obj: Obs, value: torch.Tensor | None) -> None:
        obj.__dict__[self.key] = value


@dataclass(frozen=True)
class Obs:
    """Team observation, batch first. Dims: B envs, N agents, M consumers, K kinds, n space."""

    agent_pos: torch.Tensor
    """[B, N, n] own positions p_i."""
    agent_supply: torch.Tensor
    """[B, N, K] own supplies so_i (zero on kinds not carried)."""
    consumer_pos: torch.Tensor
    """[B, M, n] consumer positions d_m."""
    consumer_demand: torch.Tensor
    """[B, M, K] outstanding demands de_m(t) (zero on kinds not demanded)."""
    consumer_radius: torch.Tensor
    """[B, M] interaction radii R_m."""
    kind_mode: torch.Tensor
    """[K] long, depletion mode per kind: 0 instantaneous, 1 persistent."""
    S: torch.Tensor = _Support()  # type: ignore[assignment]
    """[B, N, N] left-normalized adjacency D^-1 A of the communication graph (zero rows if
    isolated); passed as None with ``neighbors``, then built from them when first read."""
    active: torch.Tensor
    """[B, N] bool, False for disabled agents (they are not in the graph)."""
    consumer_demand0: torch.Tensor | None = None
    """[B, M, K] initial demands de_m(0) (``EnvConfig.observe_coverage``; else None)."""
    consumer_supply: torch.Tensor | None = None
    """[B, M, K] persistent supply of the active agents *at* consumer m (``at_consumer``;
    zero on instantaneous kinds; ``EnvConfig.observe_coverage``; else None)."""
    consumer_present: torch.Tensor | None = None
    """[B, M] number of active agents *at* consumer m (``at_consumer``), as a float
    (``EnvConfig.observe_presence``; else None)."""
    neighbors: Neighbors | None = None
    """``S`` as neighbour lists ``[B, N, k]`` (``graph.Neighbors``: the ``j`` with
    ``S_ij != 0`` in increasing ``j``, then padding ``j = i``, weight 0), where the env's graph
    is sparse; else None."""

    @property
    def stored_S(self) -> torch.Tensor | None:
        """``S`` if it was given or already built, else None (lists only; no build)."""
        return self.__dict__["S"]

    @property
    def batch_size(self) -> int:
        return self.agent_pos.shape[0]

    @property
    def n_agents(self) -> int:
        return self.agent_pos.shape[1]

    @property
    def n_consumers(self) -> int:
        return self.consumer_pos.shape[1]

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> Obs:
        """``fn`` applied to every batched field (all but ``kind_mode``, which is kept):
        indexing, reshaping, chunking or moving the whole observation at once."""
        kw = {name: fn(getattr(self, name)) for name in BATCHED_FIELDS if name != "S"}
        for name in OPTIONAL_FIELDS:
            v = getattr(self, name)
            kw[name] = None if v is None else fn(v)
        S, nbr = self.stored_S, self.neighbors
        kw["S"] = None if S is None else fn(S)  # (lists only: S stays to be built)
        kw["neighbors"] = None if nbr is None else Neighbors(*(fn(v) for v in nbr))
        return replace(self, **kw)

    @staticmethod
    def stack(seq: Sequence[Obs]) -> Obs:
        """Observations of consecutive steps, ``[B, ...]`` each, as one ``[T, B, ...]``."""
        lists = all(o.neighbors is not None and o.stored_S is None for o in seq)
        lists = lists and len({o.neighbors.idx.shape for o in seq}) == 1
        kw = {
            name: torch.stack([getattr(o, name) for o in seq])
            for name in BATCHED_FIELDS
            if not (lists and name == "S")
        }
        for name in OPTIONAL_FIELDS:
            if getattr(seq[0], name) is not None:
                kw[name] = torch.stack([getattr(o, name) for o in seq])
        if lists:  # (the env's lists have the width of the cap: the same at every step)
            kw["S"] = None
            kw["neighbors"] = Neighbors(*(torch.stack(v) for v in zip(*(o.neighbors for o in seq))))
        return Obs(**kw, kind_mode=seq[0].kind_mode)

    def index(self, idx: torch.Tensor | slice | int) -> Obs:
        """The observation of a subset of environments (the batch dim is kept)."""
        if isinstance(idx, int):
            idx = slice(idx, idx + 1)
        return self.map(lambda v: v[idx])

    def to(self, device: torch.device | str) -> Obs:
        return replace(self.map(lambda v: v.to(device)), kind_mode=self.kind_mode.to(device))


#: The optional fields (None unless ``EnvConfig.observe_coverage`` / ``observe_presence``),
#: batched when present.
OPTIONAL_FIELDS = ("consumer_demand0", "consumer_supply", "consumer_present")
#: Every field of ``Obs`` that is always present with the batch dimension (all but
#: ``kind_mode``, the optional ones and ``neighbors``, another form of ``S``).
BATCHED_FIELDS = tuple(
    f.name
    for f in fields(Obs)
    if f.name not in ("kind_mode", "neighbors") and f.name not in OPTIONAL_FIELDS
)


def flatten_obs(obs: Obs) -> torch.Tensor:
    """Each agent's local observation as one flat vector, ``[B, N, obs_dim]``.

    Layout per agent: ``[p_i (n), so_i (K), (d_m (n), de_m (K), R_m (1)) for m in 1..M,
    mode (K)]``, matching ``EnvConfig.obs_dim``. ``S`` is not included: neighbours' messages
    are exchanged by the model.
    """
    B, N, _ = obs.agent_pos.shape
    M = obs.consumer_pos.shape[1]
    cons = torch.cat(
        [obs.consumer_pos, obs.consumer_demand, obs.consumer_radius.unsqueeze(-1)], dim=-1
    )  # [B, M, n + K + 1]
    cons = cons.reshape(B, 1, -1).expand(B, N, -1)  # [B, N, M (n + K + 1)]
    mode = obs.kind_mode.to(obs.agent_pos.dtype).expand(B, N, -1)  # [B, N, K]
    del M
    return torch.cat([obs.agent_pos, obs.agent_supply, cons, mode], dim=-1)
