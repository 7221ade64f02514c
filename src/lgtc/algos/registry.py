"""The table of training methods: everything that differs between them, in one place.

A method is one row of ``ALGOS``: which trainer runs it (and so which section of
``TrainConfig`` it reads), the network variant, the critic, whether the contraction
regularizer is added, how per-agent values are mixed and which reward is learned. No other
module tests a method's name; adding a method is adding a row (and, for a new kind of
trainer, a class implementing ``lgtc.algos.trainer.Trainer``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from lgtc.models.config import VARIANTS
from lgtc.validation import requirer

TRAINER_NAMES = ("ppo", "sac")
VALUE_HEADS = {"ppo": ("value", "vector_value"), "sac": ("soft_q",)}
MIXERS = ("vdn", "qmix")
REWARDS = ("agent", "team")

_require = requirer("AlgoSpec")


@dataclass(frozen=True)
class AlgoSpec:
    """One training method."""

    name: str
    """The method's name (``TrainConfig.algo``, file names of the comparison)."""
    label: str
    """Its name in tables and legends."""
    trainer: str
    """'ppo' (on-policy ``PPOTrainer``, reads ``TrainConfig.ppo``) or 'sac' (off-policy
    ``SACTrainer``, reads ``TrainConfig.sac``)."""
    variant: str
    """``ModelConfig.variant`` of the networks: 'lgtc' (cluster-consensus state, paper Eq. 6)
    or 'ippo' (consensus-free, attention on the current input)."""
    value_head: str
    """The critic: 'value' (per-agent ``V_i``), 'vector_value' (one value per consumer,
    weighted by the critic's attention Xi into ``V_i``: MOMAPPO) or 'soft_q' (twin per-agent
    soft ``Q_i(z_i, a_i)``, ``lgtc.models.critics.SoftQNet``)."""
    regularizer: bool
    """Add ``alpha Pi`` of both networks to the loss (paper Eq. 14-15)."""
    mixer: str | None
    """How per-agent values make the team's: None (every agent learns its own), 'vdn' (sum)
    or 'qmix' (monotonic mixing network on the global state)."""
    reward: str
    """What is learned from: 'agent' (each agent its own ``rw_i``, DTDE) or 'team' (the mean
    over the agents of ``rw_i``, the value-decomposition setting)."""
    squash: bool
    """Actions ``clip_velocity(v_max tanh z)`` of a tanh-squashed Gaussian (SAC) instead of
    ``clip_velocity(z)``."""
    cost: float = 1.0
    """Relative training time per environment step (orders the comparison's parallel runs)."""

    def __post_init__(self) -> None:
        _require(self.trainer in TRAINER_NAMES, "trainer", f"one of {TRAINER_NAMES}", self.trainer)
        _require(self.variant in VARIANTS, "variant", f"one of {VARIANTS}", self.variant)
        heads = VALUE_HEADS[self.trainer]
        _require(self.value_head in heads, "value_head", f"one of {heads}", self.value_head)
        _require(self.reward in REWARDS, "reward", f"one of {REWARDS}", self.reward)
        _require(
            not self.regularizer or self.variant == "lgtc",
            "regularizer",
            "False unless variant='lgtc' (only the LGTC cell has Theorem 1's conditions)",
            self.regularizer,
        )
        want_mixer = self.trainer == "sac"  # the SAC trainer learns a team value
        _require(
            (self.mixer in MIXERS) if want_mixer else self.mixer is None,
            "mixer",
            f"one of {MIXERS} for the sac trainer, None for ppo",
            self.mixer,
        )
        _require(
            self.mixer is None or self.reward == "team",
            "reward",
            "'team' with a mixer (a mixed value regresses the team reward)",
            self.reward,
        )
        _require(self.cost > 0, "cost", "a number > 0", self.cost)


ALGOS: dict[str, AlgoSpec] = {
    s.name: s
    for s in (
        AlgoSpec("lgtc-ippo", "LGTC-IPPO", "ppo", "lgtc", "value", True, None, "agent", False, 1.4),
        AlgoSpec("ippo", "IPPO", "ppo", "ippo", "value", False, None, "agent", False, 1.0),
        AlgoSpec("momappo", "MOMAPPO", "ppo", "ippo", "vector_value", False, None, "agent", False, 1.1),
        AlgoSpec("vdn-sac", "VDN-SAC", "sac", "ippo", "soft_q", False, "vdn", "team", True, 4.7),
        AlgoSpec("qmix-sac", "QMIX-SAC", "sac", "ippo", "soft_q", False, "qmix", "team", True, 5.2),
    )
}  # fmt: skip
"""Every method, in the order of tables and legends. ``cost``: measured in
docs/results/compare_paper (an IPPO run of 270k steps took 4.6 minutes)."""


def algo_spec(name: str) -> AlgoSpec:
    """The row of ``name``; a clear error naming the accepted values otherwise."""
    if name not in ALGOS:
        raise ValueError(f"algo={name!r} is invalid: accepted values are {tuple(ALGOS)}")
    return ALGOS[name]


def team_reward(reward: torch.Tensor) -> torch.Tensor:
    """``[B, N] -> [B]``: the mean over the N agents of ``rw_i`` (disabled agents' are 0), the
    team reward of the 'team' methods; the mean keeps the scale of the per-agent return."""
    return reward.mean(-1)


def learned_reward(reward: torch.Tensor, kind: str) -> torch.Tensor:
    """``[B, N]`` reward the agents learn from: their own (``kind='agent'``) or the team
    reward given to each of them (``'team'``)."""
    if kind == "agent":
        return reward
    return team_reward(reward).unsqueeze(-1).expand_as(reward)
