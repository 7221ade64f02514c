"""Named training recipes: the paper's literal settings and this project's default.

- ``"paper"``: the paper's network (``ModelConfig.encoder = "paper"``, ``G = F = 64``, final
  MLP ``[256, 256]``) trained with Table I's settings (Adam ``2e-4``, 4 epochs, minibatches of
  64 chunks, rollout 6144 over 32 environments), with the paper's reward.
- ``"default"``: ``TrainConfig()``, the recipe that learns best per CPU-minute on the default
  task (the agent-relative encoder, a smaller and faster network and update; the evidence is
  the table of experiments in docs/design.md).
- ``"guided"``: ``"default"`` with the centralized expert as teacher (``teacher="expert"``):
  while the imitation weight decays linearly to 0 over the run, the student also imitates the
  expert's consumer and velocity in the states it visits (docs/design.md, teacher-student
  training); the final loss is the paper's. Its run is 921,600 steps (about 8 CPU-minutes).
- ``"guided-events"``: ``"guided"`` trained on episodes of which half have one mid-episode
  event (drain, loss, loss2, join, demand; ``lgtc.env.events``), with each consumer's initial
  demand and present supply observed (``EnvConfig.observe_coverage``) and read by the encoder
  (``ModelConfig.coverage_features``): the adaptation recipe of docs/design.md (issue 21).
  About 15 CPU-minutes (the events' reassignments).
- ``"guided-adapt"``: ``"guided-events"`` with the imitation weight kept near 1 for the whole
  run instead of decaying to 0: the expert's parking of free agents at uncovered consumers is
  taught to the end; the best re-cover rates of docs/design.md (issue 21), the final loss not
  the paper's. About 13-15 CPU-minutes.
- ``"guided-presence"``: ``"guided-adapt"`` with an event in every training episode
  (``event_prob = 1``) and each consumer's count of the agents inside it observed
  (``EnvConfig.observe_presence``) and read by the encoder (``ModelConfig.presence_features``):
  the best re-cover rates after losses of docs/design.md ("Adaptation, fourth round").
- ``"guided-presence-ippo"``: ``"guided-presence"`` with the consensus-free IPPO network
  (``algo="ippo"``): level with it after drains, losses, joins and demand changes, better in
  the paper's discharge scene, and cheaper to train (docs/design.md, "Adaptation, fifth
  round": the consensus state carries nothing the adaptation uses). ``lgtc demo``'s recipe
  (13.3 CPU-minutes alone on a 2-core machine, "Adaptation, sixth round").
- ``"guided-curriculum"``: ``"guided-presence-ippo"`` with a curriculum on the events: from
  half the run on (460,800 steps) every new episode's event is a drain, a loss or a double
  loss (``TrainConfig.late_event_kinds``), the kinds it re-covered least after. Higher
  re-cover rates after drains and losses on every seed, the default task 0.005 lower
  ("Adaptation, sixth round").
- ``"guided-sizes"``: ``"guided-presence-ippo"`` trained jointly on the paper's discharge team
  size (5 agents, 3 consumers) beside the task's (``mixed_sizes``, every size in every
  update): the highest re-cover rates after losses of docs/design.md ("Adaptation, sixth
  round").

``lgtc train --preset paper`` starts from a preset; any other flag then overrides it.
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

#: The default recipe taught by the centralized expert while the imitation weight decays.
GUIDED = TrainConfig(
    teacher="expert",
    run=RunConfig(total_steps=921_600),
    ppo=PPOConfig(imitation_target="both", imitation_steps=921_600),
)

#: ``GUIDED`` with events in training and the consumers' coverage observed (issue 21).
GUIDED_EVENTS = replace(
    GUIDED,
    env=replace(
        GUIDED.env,
        event_kinds=("drain", "loss", "loss2", "join", "demand"),
        event_prob=0.5,
        observe_coverage=True,
    ),
    model=replace(GUIDED.model, coverage_features=True),
)

#: The adaptation recipe: ``GUIDED_EVENTS`` with the teacher kept on for the whole run
#: (docs/design.md, "Adaptation, third round": run K2). ``imitation_steps`` far beyond the
#: run's length leaves the weight at 1 - 921,600 / 1e8, about 0.99, at the end.
GUIDED_ADAPT = replace(GUIDED_EVENTS, ppo=replace(GUIDED_EVENTS.ppo, imitation_steps=100_000_000))

#: ``GUIDED_ADAPT`` with an event in every episode and the consumers' presence count observed
#: (docs/design.md, "Adaptation, fourth round": run P2).
GUIDED_PRESENCE = replace(
    GUIDED_ADAPT,
    env=replace(GUIDED_ADAPT.env, event_prob=1.0, observe_presence=True),
    model=replace(GUIDED_ADAPT.model, presence_features=True),
)

#: ``GUIDED_PRESENCE`` with the consensus-free network (docs/design.md, "Adaptation, fifth
#: round": runs gp-ippo-s0/1/2).
GUIDED_PRESENCE_IPPO = replace(GUIDED_PRESENCE, algo="ippo")

#: ``GUIDED_PRESENCE_IPPO`` whose second half draws only the events that take an agent away
#: (docs/design.md, "Adaptation, sixth round": runs l1-late-s0/1/2).
GUIDED_CURRICULUM = replace(
    GUIDED_PRESENCE_IPPO, late_event_kinds=("drain", "loss", "loss2"), late_events_at=460_800
)

#: ``GUIDED_PRESENCE_IPPO`` with the discharge scene's team size trained beside the task's
#: (docs/design.md, "Adaptation, sixth round": runs n1-sizes-s0/1/2).
GUIDED_SIZES = replace(GUIDED_PRESENCE_IPPO, mixed_sizes=((5, 3),))

PRESETS: dict[str, TrainConfig] = {
    "default": TrainConfig(),
    "guided": GUIDED,
    "guided-events": GUIDED_EVENTS,
    "guided-adapt": GUIDED_ADAPT,
    "guided-presence": GUIDED_PRESENCE,
    "guided-presence-ippo": GUIDED_PRESENCE_IPPO,
    "guided-curriculum": GUIDED_CURRICULUM,
    "guided-sizes": GUIDED_SIZES,
    "paper": PAPER,
}


def preset(name: str) -> TrainConfig:
    """The ``TrainConfig`` of a named recipe (a frozen dataclass: ``dataclasses.replace`` it)."""
    if name not in PRESETS:
        raise ValueError(f"preset={name!r} is invalid: accepted values are {tuple(PRESETS)}")
    return PRESETS[name]
