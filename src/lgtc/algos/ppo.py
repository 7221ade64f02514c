"""IPPO / LGTC-IPPO / MOMAPPO training on the batched environment (paper §III.C, Table I).

Decentralized training and execution: parameters are shared across agents, but each agent's
advantage and value come from its own reward (IPPO; ``AlgoSpec.reward``). Policy and value are
two networks of one architecture with separate parameters; the method's row of ``ALGOS`` gives
the variant, the critic head and whether the regularizer is added. The recurrent LGTC state is
handled by stored states and BPTT over sequence chunks (see ``lgtc.algos.buffer``).

A ``Team`` is one batch of environments of one team size with the rollout state it carries
across iterations (``mixed_sizes``: one team per size, taken in turn). ``collect`` rolls the
current team out one ``Step`` at a time and stacks them (``Rollout.stack``); ``update`` is GAE
and clipped-surrogate minibatches, with the ``Teacher``'s labels and imitation loss added
while its weight lasts (``lgtc.algos.teacher``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from lgtc.algos.buffer import Rollout, Step
from lgtc.algos.config import TrainConfig
from lgtc.algos.losses import clipped_surrogate, normalize_advantages, value_loss
from lgtc.algos.registry import learned_reward
from lgtc.algos.returns import gae
from lgtc.algos.teacher import Labels, Teacher
from lgtc.algos.trainer import EpisodeStats
from lgtc.checkpoint import optimizer_from_flat, optimizer_to_flat, prefixed, unprefixed
from lgtc.control.cbf import CBFConfig, CBFFilter
from lgtc.env import EnvConfig, Obs, ResourceEnv
from lgtc.models import LGTCNet, clip_velocity


@dataclass
class Team:
    """One batch of environments of one team size and the rollout state it carries from one
    iteration to the next: the observation, the recurrent states of both networks before the
    next step, which environments start an episode at it, and the episode figures."""

    env: ResourceEnv
    obs: Obs
    x_pi: torch.Tensor  # [B, N, F] policy state
    x_v: torch.Tensor  # [B, N, F] value state
    first: torch.Tensor  # [B] bool
    stats: EpisodeStats

    @classmethod
    def new(
        cls, env_cfg: EnvConfig, B: int, seed: int, policy: LGTCNet, value: LGTCNet,
        device: torch.device,
    ) -> Team:  # fmt: skip
        """A fresh batch on ``device`` (the networks' too)."""
        env, N = ResourceEnv(env_cfg, batch_size=B, seed=seed, device=device), env_cfg.n_agents
        return cls(env, env.observe(), policy.initial_state(B, N), value.initial_state(B, N),
                   torch.ones(B, dtype=torch.bool, device=device),
                   EpisodeStats(B, device))  # fmt: skip

    def state_dict(self, env_key: str, key: str) -> dict[str, torch.Tensor]:
        """The team's state, the environments' under ``env_key.``, the rest under ``key.``."""
        t = {**prefixed(env_key, self.env.state_dict()), f"{key}.x_pi": self.x_pi,
             f"{key}.x_v": self.x_v, f"{key}.first": self.first}  # fmt: skip
        return {**t, **prefixed(key, self.stats.state_tensors())}

    def load_state_dict(self, tensors: dict[str, torch.Tensor], env_key: str, key: str) -> None:
        self.env.load_state_dict(unprefixed(env_key, tensors))
        dev = self.env.device  # a checkpoint holds CPU tensors
        self.x_pi, self.x_v = tensors[f"{key}.x_pi"].to(dev), tensors[f"{key}.x_v"].to(dev)
        self.first = tensors[f"{key}.first"].to(dev)
        self.stats.load_state_tensors(unprefixed(key, tensors))
        self.obs = self.env.observe()


#: The episode figures logged per extra team size in ``mixed_update = 'joint'``
#: (``PPOTrainer.status``: ``team{k}_<figure>``, k as in ``TrainConfig.team_envs``).
SIZE_FIGURES = ("episode_return", "demand_satisfied", "collisions", "episodes")


def _team_keys(k: int) -> tuple[str, str]:
    """Checkpoint prefixes of team ``k``: team 0 under the names of a single-size run."""
    return ("env", "trainer") if k == 0 else (f"team{k}.env", f"team{k}")


class PPOTrainer:
    """The ``Trainer`` of the 'ppo' methods (``lgtc.algos.registry``): owns the teams of
    environments, the two networks, the optimizer, the teacher and every RNG of a run.
    ``collect`` is one rollout of ``run.iteration_steps`` transitions of one team (or, with
    ``mixed_update = 'joint'``, one rollout per team, together that many), ``update`` one PPO
    update on it. Every tensor lives on ``run.device``; the generator
    (action noise, minibatch order) is a CPU one, its draws moved there."""

    log_fields = (
        "policy_loss", "value_loss", "regularizer", "entropy", "approx_kl", "clip_frac",
        "explained_variance", "action_std", "grad_norm_policy", "grad_norm_value",
        "imitation_coef", "imitation_loss", "action_imitation_loss", "teacher_agreement",
    )  # fmt: skip

    def __init__(self, cfg: TrainConfig) -> None:
        if cfg.spec.trainer != "ppo":
            raise ValueError(f"PPOTrainer trains the 'ppo' methods, got algo={cfg.algo!r}")
        self.cfg, self.spec = cfg, cfg.spec
        self.device = cfg.run.torch_device()
        torch.manual_seed(cfg.seed)  # parameters drawn on the CPU, then moved: any device
        self.policy = LGTCNet(cfg.model_config, "policy").to(self.device)
        self.value = LGTCNet(cfg.model_config, self.spec.value_head).to(self.device)
        self.opt = torch.optim.Adam(
            [{"params": self.policy.parameters()}, {"params": self.value.parameters()}],
            lr=cfg.ppo.lr,
        )
        self.gen = torch.Generator().manual_seed(cfg.seed + 7919)
        # one team per trained size (``mixed_sizes``; ``mixed_update``: all of them in every
        # iteration, or in turn); team 0 is the task's, seeded as a single-size run is
        self.teams = [
            Team.new(e, B, cfg.seed + 104_729 * k, self.policy, self.value, self.device)
            for k, (e, B) in enumerate(zip(cfg.team_envs, cfg.team_num_envs))
        ]
        self.team = self.teams[0]  # the last rollout's (its episode figures: ``stats``)
        self.teacher = Teacher(cfg) if cfg.teacher is not None else None
        # TrainConfig.safety_filter: one filter for every team size (same arena, speed, radius)
        self.cbf = CBFFilter(CBFConfig.from_env(cfg.env)) if cfg.safety_filter else None
        self.iteration = 0
        self.env_steps = 0
        self._size_logs: dict[str, float] = {}  # the extra sizes' figures since ``status``
        if self._joint():  # their columns in progress.csv (``SIZE_FIGURES``)
            extra = [f"team{k}_{f}" for k in range(1, len(self.teams)) for f in SIZE_FIGURES]
            self.log_fields = (*PPOTrainer.log_fields, *extra)

    def _joint(self) -> bool:
        """Whether every iteration collects every team size (``mixed_update = 'joint'``)."""
        return self.cfg.mixed_update == "joint" and len(self.teams) > 1

    @property
    def env(self) -> ResourceEnv:
        """The current team's environments."""
        return self.team.env

    @property
    def stats(self) -> EpisodeStats:
        """The current team's episode figures."""
        return self.team.stats

    # ------------------------------------------------------------------ state
    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        """Everything the run depends on, for an exact resume: weights, Adam moments, RNG
        states, and each team's environments, recurrent states and running episode sums."""
        opt_t, opt_meta = optimizer_to_flat(self.opt)
        t = {
            **prefixed("policy", self.policy.state_dict()),
            **prefixed("value", self.value.state_dict()),
            **prefixed("opt", opt_t),
            "trainer.gen": self.gen.get_state(),
            "trainer.torch_rng": torch.get_rng_state(),
        }
        for k, team in enumerate(self.teams):
            t.update(team.state_dict(*_team_keys(k)))
        return t, {"optimizer": opt_meta}

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.policy.load_state_dict(unprefixed("policy", tensors))
        self.value.load_state_dict(unprefixed("value", tensors))
        optimizer_from_flat(self.opt, unprefixed("opt", tensors), meta["optimizer"])
        self.gen.set_state(tensors["trainer.gen"])
        torch.set_rng_state(tensors["trainer.torch_rng"])
        for k, team in enumerate(self.teams):
            team.load_state_dict(tensors, *_team_keys(k))

    def status(self) -> dict[str, float]:
        """``mixed_update = 'joint'``: the episode figures of every size but the task's
        (``team{k}_<figure>``, ``SIZE_FIGURES``) over the episodes they finished since the
        last call; the task's are the row's own (``stats``)."""
        out, self._size_logs = self._size_logs, {}
        return out

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def collect(self) -> Rollout | list[Rollout]:
        """Roll the policy out for ``run.steps_per_env`` steps of every environment of this
        iteration's team (mixed sizes: the teams in turn), or of every team
        (``mixed_update = 'joint'``: one rollout per size; the episode figures of the sizes
        other than the task's go to ``status``)."""
        T = self.cfg.run.steps_per_env
        with self.policy.frozen(), self.value.frozen():
            if self._joint():
                rollouts = [self._collect(team, T) for team in self.teams]
                # one collect per iteration (run.iteration_steps is num_envs x steps_per_env)
                self._size_logs = {
                    f"team{k}_{f}": v
                    for k, team in enumerate(self.teams[1:], start=1)
                    for f, v in team.stats.pop().items()
                    if f in SIZE_FIGURES
                }
                self.team = self.teams[0]
                return rollouts
            self.team = self.teams[self.iteration % len(self.teams)]
            return self._collect(self.team, T)

    def _collect(self, team: Team, T: int) -> Rollout:
        """``T`` steps of every environment of ``team``, labelled by the teacher while its
        weight lasts."""
        if self.cfg.late_event_kinds:  # the event curriculum (TrainConfig.late_event_kinds)
            team.env.set_event_kinds(
                self.cfg.event_kinds_at(self.iteration * self.cfg.run.iteration_steps)
            )
        label = None
        if self.teacher is not None and self.imitation_coef() > 0:
            label = self.teacher.labeller(team.env.cfg)
        # the teacher labels the state the student acts in, before it acts
        steps = [
            self._step(team, label(team.env) if label else (None, None, None)) for _ in range(T)
        ]
        self.env_steps += T * team.env.B
        return Rollout.stack(steps, self._value(team.obs, team.x_v)[0])

    def _step(self, team: Team, labels: Labels) -> Step:
        """One batched step of ``team``: act, step the environments, reset those whose
        episode ended (and the recurrent states there); the step as stored."""
        env, obs = team.env, team.obs
        pout, x_pi, _ = self.policy(obs, team.x_pi)
        v, x_v = self._value(obs, team.x_v)
        z = pout.sample(self._noise(pout.mean))
        u = clip_velocity(z, self.cfg.env.v_max)
        if self.cbf is not None:  # TrainConfig.safety_filter: the filter acts as on a robot
            u = self.cbf.filter_obs(obs, u, env.cfg.comm_max_neighbors)
        nxt, r, term, trunc, info = env.step(u)
        team.stats.add(r, info)
        done = term | trunc
        fv = torch.zeros_like(v)
        if done.any():
            fv = self._value(nxt, x_v)[0] * done.unsqueeze(-1)
            team.stats.finish(done, info, env)
            nxt = env.reset_where(done)
            x_pi, x_v = LGTCNet.reset_state(x_pi, done), LGTCNet.reset_state(x_v, done)
        step = Step(
            obs=obs, x_pi=team.x_pi, x_v=team.x_v, first=team.first, actions=z,
            logp=pout.log_prob(z), values=v, rewards=learned_reward(r, self.spec.reward),
            terminated=term, truncated=trunc, final_values=fv, teacher=labels[0],
            teacher_action=labels[1], after_event=labels[2],
        )  # fmt: skip
        team.obs, team.x_pi, team.x_v, team.first = nxt, x_pi, x_v, done
        return step

    def _noise(self, like: torch.Tensor) -> torch.Tensor:
        """Standard normal draws of ``like``'s shape from the CPU generator, on its device."""
        return torch.randn(like.shape, generator=self.gen).to(like.device)

    def _scalar_value(self, out: torch.Tensor, aux) -> torch.Tensor:
        """``[.., N]`` per-agent value. MOMAPPO: the vector critic ``[.., N, M]`` (one value per
        consumer) is combined by the critic's own attention weights ``Xi [.., N, M]``, and this
        weighted sum is what the scalar return trains (paper §IV)."""
        return (out * aux.xi).sum(-1) if self.spec.value_head == "vector_value" else out

    def _value(self, obs, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, x_next, aux = self.value(obs, x)
        return self._scalar_value(out, aux), x_next

    # ------------------------------------------------------------------ update
    def imitation_coef(self) -> float:
        """Weight of the imitation term in this iteration's update (``Teacher.coef``); 0
        without a teacher."""
        return 0.0 if self.teacher is None else self.teacher.coef(self.iteration)

    def learning_rate(self) -> float:
        """The learning rate of the coming update (``PPOConfig.anneal_lr``)."""
        p = self.cfg.ppo
        if not p.anneal_lr:
            return p.lr
        return p.lr * max(0.0, 1.0 - self.iteration / self.cfg.run.n_iterations)

    def update(self, ro: Rollout | list[Rollout]) -> dict[str, float]:
        """GAE, then ``epochs`` passes of minibatches of ``batch_size`` sequence chunks; the
        figures of ``log_fields`` averaged over the minibatches. A list (one rollout per team
        size, ``mixed_update = 'joint'``): the advantages normalized per size, and each
        gradient step averages the losses of one minibatch of every size (each
        ``batch_size / sizes`` chunks, as many steps as the largest size's chunks need)."""
        p = self.cfg.ppo
        for group in self.opt.param_groups:
            group["lr"] = self.learning_rate()
        seqs = [self._sequences(r) for r in (ro if isinstance(ro, list) else [ro])]
        bs = max(1, p.batch_size // len(seqs))
        steps = max(-(-s.n_seqs // bs) for s in seqs)
        logs: dict[str, list[float]] = {}
        for _ in range(p.epochs):
            perms = [torch.randperm(s.n_seqs, generator=self.gen).to(self.device) for s in seqs]
            for k in range(steps):
                mbs = [s.select(pm[k * bs : (k + 1) * bs]) for s, pm in zip(seqs, perms)]
                d = self._minibatch([m for m in mbs if m.n_seqs > 0])
                for key, v in d.items():
                    logs.setdefault(key, []).append(v)
                if p.target_kl is not None and d["approx_kl"] > p.target_kl:
                    return _means(logs)
        return _means(logs)

    def _sequences(self, ro: Rollout) -> Rollout:
        """GAE on one rollout (advantages normalized if ``ppo.norm_adv``), cut in chunks."""
        p = self.cfg.ppo
        term, trunc = ro.terminated.unsqueeze(-1), ro.truncated.unsqueeze(-1)  # [T, B, 1]
        adv, ret = gae(ro.rewards, ro.values, ro.next_values, term, trunc, p.gamma, p.lam)
        if p.norm_adv:
            adv = normalize_advantages(adv, ro.valid)
        return replace(ro, advantages=adv, returns=ret).chunks(p.chunk_len)

    def _minibatch(self, mbs: list[Rollout]) -> dict[str, float]:
        """One gradient step on the mean of the losses of the minibatches ``mbs`` (one per
        team size; a single one otherwise), their figures averaged."""
        p = self.cfg.ppo
        losses, figs = zip(*(self._loss(mb) for mb in mbs))
        loss = torch.stack(losses).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        gn_pi = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), p.max_grad_norm)
        gn_v = torch.nn.utils.clip_grad_norm_(self.value.parameters(), p.max_grad_norm)
        self.opt.step()
        out = {k: sum(f[k] for f in figs) / len(figs) for k in figs[0]}
        return out | {"grad_norm_policy": gn_pi.item(), "grad_norm_value": gn_v.item()}

    def _loss(self, mb: Rollout) -> tuple[torch.Tensor, dict[str, float]]:
        """The loss on sequences ``mb`` (fields ``[L, b, ...]``), replayed from the states
        stored at their first step: the clipped surrogate, the value loss, the method's
        regularizer, the entropy bonus and, while its weight lasts, the teacher's imitation
        loss; and its figures."""
        p = self.cfg.ppo
        assert mb.advantages is not None and mb.returns is not None
        pout, _, aux_pi = self.policy.forward_sequence(mb.obs, mb.x_pi[0], mb.first)
        vout, _, aux_v = self.value.forward_sequence(mb.obs, mb.x_v[0], mb.first)
        v = self._scalar_value(vout, aux_v)
        valid = mb.valid
        pg, dpg = clipped_surrogate(
            pout.log_prob(mb.actions), mb.logp, mb.advantages, p.clip, valid
        )
        vl, dv = value_loss(v, mb.returns, valid)
        ent = (pout.entropy() * valid).sum() / valid.sum().clamp_min(1)
        reg = torch.zeros((), device=self.device)
        if self.spec.regularizer:
            reg = self.policy.regularizer(aux_pi) + self.value.regularizer(aux_v)
        loss = pg + vl + p.reg_alpha * reg - p.ent_coef * ent
        coef = self.imitation_coef()
        imitation = {"imitation_loss": 0.0, "action_imitation_loss": 0.0,
                     "teacher_agreement": float("nan")}  # fmt: skip
        if self.teacher is not None and coef > 0:
            il, imitation = self.teacher.loss(pout, aux_pi, mb)
            loss = loss + coef * il
        return loss, {
            "policy_loss": pg.item(), "value_loss": vl.item(), "regularizer": reg.item(),
            "entropy": ent.item(), "approx_kl": dpg["approx_kl"].item(),
            "clip_frac": dpg["clip_frac"].item(),
            "explained_variance": dv["explained_variance"].item(),
            "action_std": pout.std.mean().item(), "imitation_coef": coef, **imitation,
        }  # fmt: skip


def _means(logs: dict[str, list[float]]) -> dict[str, float]:
    return {k: sum(v) / len(v) for k, v in logs.items()}
