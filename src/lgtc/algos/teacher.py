"""The centralized expert as a teacher of the PPO methods (``TrainConfig.teacher='expert'``).

While its weight decays linearly to 0 (``PPOConfig.imitation_coef`` over ``imitation_steps``
environment steps), the student also imitates, in the states it visits itself, the expert's
choice of consumer (the env's optimal Eq. QP assignment, on the policy's attention ``Xi``)
and its velocity (on the policy's mean action); ``PPOConfig.imitation_target`` picks which.
The student never observes the labels (docs/design.md, teacher-student training). Once the
weight is 0 the loss is the paper's. The labels are made on the environments' device
(``RunConfig.device``; the expert's QPs and the assignment run on the CPU and are moved there).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from lgtc.algos.buffer import Rollout
from lgtc.algos.config import TrainConfig
from lgtc.algos.losses import action_imitation, attention_imitation
from lgtc.control.expert import Expert
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.models import Aux, PolicyOutput

#: The teacher's labels of one visited state: the consumer ``[B, N]`` long (-1: none), the
#: velocity ``[B, N, n]``, each None where ``imitation_target`` leaves it out, and whether the
#: episode's event has happened ``[B]`` bool (None unless ``imitation_event_extra > 0``).
Labels = tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]


class Teacher:
    """Labels of the visited states and the imitation loss on them."""

    def __init__(self, cfg: TrainConfig) -> None:
        p = cfg.ppo
        self.coef0, self.decay_steps, self.target = (
            p.imitation_coef,
            p.imitation_steps,
            p.imitation_target,
        )
        self.iteration_steps, self.v_max = cfg.run.iteration_steps, cfg.env.v_max
        self.event_extra = p.imitation_event_extra

    def coef(self, iteration: int) -> float:
        """The imitation weight of iteration ``iteration`` (0-based): linear decay to 0 over
        ``imitation_steps`` environment steps, counted at the start of the iteration."""
        done = iteration * self.iteration_steps
        return self.coef0 * max(0.0, 1.0 - done / self.decay_steps)

    def labeller(self, env_cfg: EnvConfig) -> Callable[[ResourceEnv], Labels]:
        """The labels of each state of one rollout on task ``env_cfg``. A fresh expert per
        rollout: its slot cache starts empty at every iteration, so a resumed run labels
        exactly as an uninterrupted one."""
        expert = Expert(env_cfg) if self.target != "consumer" else None

        def label(env: ResourceEnv) -> Labels:
            consumer = env.assignment.clone() if self.target != "action" else None
            after = env.event_done.clone() if self.event_extra > 0 else None
            return consumer, (expert.act(env) if expert is not None else None), after

        return label

    def loss(
        self, pout: PolicyOutput, aux: Aux, mb: Rollout
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The imitation loss of minibatch ``mb`` (the policy's output ``pout`` and ``aux`` on
        it): cross-entropy of the attention on the expert's consumer plus the squared error of
        the mean velocity to the expert's (``lgtc.algos.losses``), plus
        ``imitation_event_extra`` times the same on the steps after the episode's event; and
        their figures (over all steps)."""
        il, al, agree = self._terms(pout, aux, mb, mb.valid)
        logs = {
            "imitation_loss": il.item(), "action_imitation_loss": al.item(),
            "teacher_agreement": agree.item(),
        }  # fmt: skip
        loss = il + al
        if self.event_extra > 0 and mb.after_event is not None:
            after = mb.valid & mb.after_event.unsqueeze(-1)  # [L, b, N]
            if bool(after.any()):
                ia, aa, _ = self._terms(pout, aux, mb, after)
                loss = loss + self.event_extra * (ia + aa)
        return loss, logs

    def _terms(
        self, pout: PolicyOutput, aux: Aux, mb: Rollout, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The attention and action imitation losses over the samples ``mask`` and the
        attention's agreement with the teacher."""
        dev = pout.mean.device  # the trainer's (``RunConfig.device``), as the labels
        il, al = torch.zeros((), device=dev), torch.zeros((), device=dev)
        agree = torch.full((), float("nan"), device=dev)
        if mb.teacher is not None:
            il, d = attention_imitation(aux.xi, mb.teacher, mask)
            agree = d["agreement"]
        if mb.teacher_action is not None:
            al, _ = action_imitation(pout.mean, mb.teacher_action, mask, self.v_max)
        return il, al, agree
