"""Named training recipes, the starting point of ``lgtc train --preset NAME`` (any other flag
then overrides it; ``lgtc train`` without ``--preset`` starts from ``default``).

- ``"default"``: the recommended recipe (docs/experiments/recipes.md). The consensus-free IPPO
  network with the agent-relative encoder; the centralized expert as a teacher for the whole
  run (the imitation weight stays near 1: the student also imitates the expert's consumer and
  velocity in the states it visits, docs/design.md "Teacher-student training"); a
  mid-episode event (drain, loss, loss2, join, demand; ``lgtc.env.events``) in every
  training episode; each consumer's initial demand, present supply and count of the agents
  inside it observed and read by the encoder; and the paper's discharge team (5 agents, 3
  consumers) trained beside the task's (``mixed_sizes``, every size in every update).
  921,600 steps.
- ``"lgtc"``: ``"default"`` with the paper's LGTC-IPPO network (``algo="lgtc-ippo"``, the
  consensus state): the paper's method trained with this project's recipe, and the other
  side of the comparison of docs/experiments/consensus.md.
- ``"paper"``: the paper's network (``ModelConfig.encoder = "paper"``, ``G = F = 64``, final
  MLP ``[256, 256]``) trained with Table I's settings (Adam ``2e-4``, 4 epochs, minibatches of
  64 chunks, rollout 6144 over 32 environments), with the paper's reward and pure RL.

``TrainConfig()`` itself (the dataclass defaults, which stored configs are read against) is
pure RL on the static task. The recipes this project tried on the way, each written as the
flags that reproduce it, are in docs/experiments/recipes.md.
"""

from __future__ import annotations

from dataclasses import replace

from lgtc.algos.config import PPOConfig, RunConfig, TrainConfig
from lgtc.models.config import ModelConfig

#: Table I of the paper, with its network.
PAPER = TrainConfig(
    model=ModelConfig(
        encoder="paper", feat_dim=64, state_dim=64, encoder_hidden=64, hidden=(256, 256)
    ),
    run=RunConfig(num_envs=32, iteration_steps=6144),
    ppo=PPOConfig(lr=2e-4, epochs=4, batch_size=64, chunk_len=8),
)

_BASE = TrainConfig()

#: The recommended recipe. ``imitation_steps`` far beyond the run's length leaves the
#: imitation weight at 1 - 921,600 / 1e8, about 0.99, at the end.
DEFAULT = TrainConfig(
    algo="ippo",
    teacher="expert",
    mixed_sizes=((5, 3),),
    env=replace(
        _BASE.env,
        event_kinds=("drain", "loss", "loss2", "join", "demand"),
        event_prob=1.0,
        observe_coverage=True,
        observe_presence=True,
    ),
    model=replace(_BASE.model, coverage_features=True, presence_features=True),
    run=RunConfig(total_steps=921_600),
    ppo=PPOConfig(imitation_target="both", imitation_steps=100_000_000),
)

#: The recommended recipe with the paper's LGTC-IPPO network (the consensus state).
LGTC = replace(DEFAULT, algo="lgtc-ippo")

PRESETS: dict[str, TrainConfig] = {"default": DEFAULT, "lgtc": LGTC, "paper": PAPER}


def preset(name: str) -> TrainConfig:
    """The ``TrainConfig`` of a named recipe (a frozen dataclass: ``dataclasses.replace`` it)."""
    if name not in PRESETS:
        raise ValueError(f"preset={name!r} is invalid: accepted values are {tuple(PRESETS)}")
    return PRESETS[name]
