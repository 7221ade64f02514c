"""IPPO / LGTC-IPPO / MOMAPPO training on the batched environment (paper §III.C, Table I).

Decentralized training and execution: parameters are shared across agents, but each agent's
advantage and value come from its own reward (IPPO; ``AlgoSpec.reward``). Policy and value are
two networks of one architecture with separate parameters; the method's row of ``ALGOS`` gives
the variant, the critic head and whether the regularizer is added. The recurrent LGTC state is
handled by stored states and BPTT over sequence chunks (see ``lgtc.algos.buffer``).
"""

from __future__ import annotations

from dataclasses import replace

import torch

from lgtc.algos.buffer import Rollout
from lgtc.algos.config import TrainConfig
from lgtc.algos.losses import (
    action_imitation,
    attention_imitation,
    clipped_surrogate,
    normalize_advantages,
    value_loss,
)
from lgtc.algos.registry import learned_reward
from lgtc.algos.returns import gae
from lgtc.algos.trainer import EpisodeStats
from lgtc.checkpoint import optimizer_from_flat, optimizer_to_flat, prefixed, unprefixed
from lgtc.control.expert import Expert
from lgtc.env import Obs, ResourceEnv
from lgtc.models import LGTCNet, clip_velocity


class PPOTrainer:
    """The ``Trainer`` of the 'ppo' methods (``lgtc.algos.registry``): owns the environments,
    the two networks, the optimizer and every RNG of a run. ``collect`` is one rollout of
    ``run.iteration_steps`` transitions, ``update`` one PPO update on it."""

    log_fields = (
        "policy_loss", "value_loss", "regularizer", "entropy", "approx_kl", "clip_frac",
        "explained_variance", "action_std", "grad_norm_policy", "grad_norm_value",
        "imitation_coef", "imitation_loss", "action_imitation_loss", "teacher_agreement",
    )  # fmt: skip

    def __init__(self, cfg: TrainConfig) -> None:
        if cfg.spec.trainer != "ppo":
            raise ValueError(f"PPOTrainer trains the 'ppo' methods, got algo={cfg.algo!r}")
        self.cfg, self.spec = cfg, cfg.spec
        torch.manual_seed(cfg.seed)
        mcfg = cfg.model_config
        self.policy = LGTCNet(mcfg, "policy")
        self.value = LGTCNet(mcfg, self.spec.value_head)
        self.opt = torch.optim.Adam(
            [{"params": self.policy.parameters()}, {"params": self.value.parameters()}],
            lr=cfg.ppo.lr,
        )
        self.gen = torch.Generator().manual_seed(cfg.seed + 7919)
        # one team of environments per trained size (``mixed_sizes``); team 0 is the task's,
        # seeded as a single-size run is
        self.teams = [
            self._new_team(e, cfg.seed + 104_729 * k) for k, e in enumerate(cfg.team_envs)
        ]
        self._team = 0
        self._load(0)
        self.iteration = 0
        self.env_steps = 0

    def _new_team(self, env_cfg, seed: int) -> dict:
        B, N = self.cfg.run.num_envs, env_cfg.n_agents
        env = ResourceEnv(env_cfg, batch_size=B, seed=seed)
        return {
            "env": env, "obs": env.observe(), "x_pi": self.policy.initial_state(B, N),
            "x_v": self.value.initial_state(B, N), "first": torch.ones(B, dtype=torch.bool),
            "stats": EpisodeStats(B),
        }  # fmt: skip

    def _use(self, k: int) -> None:
        """Make team ``k`` the current one, saving the current one's rollout state first."""
        cur = self.teams[self._team]
        cur.update(obs=self.obs, x_pi=self.x_pi, x_v=self.x_v, first=self.first)
        self._load(k)

    def _load(self, k: int) -> None:
        """Team ``k``'s state as the current one (``env``, ``obs``, the recurrent states,
        ``first`` and ``stats`` are always the current team's)."""
        t = self.teams[k]
        self.env, self.obs, self.stats = t["env"], t["obs"], t["stats"]
        self.x_pi, self.x_v, self.first = t["x_pi"], t["x_v"], t["first"]
        self._team = k

    # ------------------------------------------------------------------ state
    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        """Everything the run depends on, for an exact resume: weights, Adam moments, RNG
        states, the environments' state and the recurrent team states."""
        opt_t, opt_meta = optimizer_to_flat(self.opt)
        self._use(self._team)  # the current team's state into its dict
        t = {
            **prefixed("policy", self.policy.state_dict()),
            **prefixed("value", self.value.state_dict()),
            **prefixed("opt", opt_t),
            "trainer.gen": self.gen.get_state(),
            "trainer.torch_rng": torch.get_rng_state(),
        }
        for k, team in enumerate(self.teams):  # team 0 under the single-size run's names
            env, tr = ("env", "trainer") if k == 0 else (f"team{k}.env", f"team{k}")
            t.update(prefixed(env, team["env"].state_dict()))
            t.update({f"{tr}.x_pi": team["x_pi"], f"{tr}.x_v": team["x_v"],
                      f"{tr}.first": team["first"]})  # fmt: skip
            t.update(prefixed(tr, team["stats"].state_tensors()))
        return t, {"optimizer": opt_meta}

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.policy.load_state_dict(unprefixed("policy", tensors))
        self.value.load_state_dict(unprefixed("value", tensors))
        optimizer_from_flat(self.opt, unprefixed("opt", tensors), meta["optimizer"])
        self.gen.set_state(tensors["trainer.gen"])
        torch.set_rng_state(tensors["trainer.torch_rng"])
        for k, team in enumerate(self.teams):
            env, tr = ("env", "trainer") if k == 0 else (f"team{k}.env", f"team{k}")
            team["env"].load_state_dict(unprefixed(env, tensors))
            team["x_pi"], team["x_v"] = tensors[f"{tr}.x_pi"], tensors[f"{tr}.x_v"]
            team["first"] = tensors[f"{tr}.first"]
            team["stats"].load_state_tensors(unprefixed(tr, tensors))
            team["obs"] = team["env"].observe()
        self._load(self._team)  # the loaded state becomes the current team's

    def status(self) -> dict[str, float]:
        return {}

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def collect(self) -> Rollout:
        """Roll the policy out for ``run.steps_per_env`` steps of every environment."""
        self._use(self.iteration % len(self.teams))  # mixed sizes: this iteration's team
        with self.policy.frozen(), self.value.frozen():
            return self._collect(self.cfg.run.steps_per_env)

    def _collect(self, T: int) -> Rollout:
        env = self.env
        seq, acts, logps, vals, rews, terms, truncs, firsts = [], [], [], [], [], [], [], []
        xs_pi, xs_v, final_v, labels, moves = [], [], [], [], []
        guided = self.imitation_coef() > 0
        target = self.cfg.ppo.imitation_target
        want_c, want_a = guided and target != "action", guided and target != "consumer"
        # a fresh expert per rollout: its slot cache starts empty at every iteration, so a
        # resumed run labels exactly as an uninterrupted one
        expert = Expert(env.cfg) if want_a else None
        for _ in range(T):
            obs = self.obs
            if want_c:  # the teacher's consumer for the state the student acts in
                labels.append(env.assignment.clone())
            if expert is not None:  # the expert's velocity in that state
                moves.append(expert.act(env))
            seq.append(obs)
            xs_pi.append(self.x_pi)
            xs_v.append(self.x_v)
            firsts.append(self.first)
            pout, x_pi, _ = self.policy(obs, self.x_pi)
            v, x_v = self._value(obs, self.x_v)
            z = pout.sample(torch.randn(pout.mean.shape, generator=self.gen))
            logps.append(pout.log_prob(z))
            acts.append(z)
            vals.append(v)
            obs, r, term, trunc, info = env.step(clip_velocity(z, self.cfg.env.v_max))
            rews.append(learned_reward(r, self.spec.reward))
            terms.append(term)
            truncs.append(trunc)
            self.stats.add(r, info)
            done = term | trunc
            fv = torch.zeros_like(v)
            if done.any():
                fv = self._value(obs, x_v)[0] * done.unsqueeze(-1)
                self.stats.finish(done, info, env)
                obs = env.reset_where(done)
                x_pi = LGTCNet.reset_state(x_pi, done)
                x_v = LGTCNet.reset_state(x_v, done)
            final_v.append(fv)
            self.obs, self.x_pi, self.x_v, self.first = obs, x_pi, x_v, done
        last_v = self._value(self.obs, self.x_v)[0]
        values = torch.stack(vals)
        done_all = (torch.stack(terms) | torch.stack(truncs)).unsqueeze(-1)  # [T, B, 1]
        nxt = torch.cat([values[1:], last_v.unsqueeze(0)])
        next_values = torch.where(done_all, torch.stack(final_v), nxt)
        self.env_steps += T * env.B
        stacked = Obs.stack(seq)
        return Rollout(
            obs=stacked, actions=torch.stack(acts), logp=torch.stack(logps), values=values,
            next_values=next_values, rewards=torch.stack(rews), terminated=torch.stack(terms),
            truncated=torch.stack(truncs), first=torch.stack(firsts), valid=stacked.active,
            x_pi=torch.stack(xs_pi), x_v=torch.stack(xs_v),
            teacher=torch.stack(labels) if want_c else None,
            teacher_action=torch.stack(moves) if want_a else None,
        )  # fmt: skip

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
        """Weight of the imitation term in this iteration's update: ``ppo.imitation_coef``
        decaying linearly to 0 over ``ppo.imitation_steps`` environment steps (counted at the
        start of the iteration); 0 without a teacher."""
        if self.cfg.teacher is None:
            return 0.0
        p, done = self.cfg.ppo, self.iteration * self.cfg.run.iteration_steps
        return p.imitation_coef * max(0.0, 1.0 - done / p.imitation_steps)

    def learning_rate(self) -> float:
        """The learning rate of the coming update (``PPOConfig.anneal_lr``)."""
        p = self.cfg.ppo
        if not p.anneal_lr:
            return p.lr
        return p.lr * max(0.0, 1.0 - self.iteration / self.cfg.run.n_iterations)

    def update(self, ro: Rollout) -> dict[str, float]:
        """GAE, then ``epochs`` passes of minibatches of ``batch_size`` sequence chunks; the
        figures of ``log_fields`` averaged over the minibatches."""
        p = self.cfg.ppo
        for group in self.opt.param_groups:
            group["lr"] = self.learning_rate()
        term, trunc = ro.terminated.unsqueeze(-1), ro.truncated.unsqueeze(-1)  # [T, B, 1]
        adv, ret = gae(ro.rewards, ro.values, ro.next_values, term, trunc, p.gamma, p.lam)
        if p.norm_adv:
            adv = normalize_advantages(adv, ro.valid)
        seqs = replace(ro, advantages=adv, returns=ret).chunks(p.chunk_len)
        logs: dict[str, list[float]] = {}
        for _ in range(p.epochs):
            perm = torch.randperm(seqs.n_seqs, generator=self.gen)
            for start in range(0, seqs.n_seqs, p.batch_size):
                d = self._minibatch(seqs.select(perm[start : start + p.batch_size]))
                for k, v in d.items():
                    logs.setdefault(k, []).append(v)
                if p.target_kl is not None and d["approx_kl"] > p.target_kl:
                    return _means(logs)
        return _means(logs)

    def _minibatch(self, mb: Rollout) -> dict[str, float]:
        """One gradient step on sequences ``mb`` (fields ``[L, b, ...]``), replayed from the
        states stored at their first step."""
        p = self.cfg.ppo
        assert mb.advantages is not None and mb.returns is not None
        pout, _, aux_pi = self.policy.forward_sequence(mb.obs, mb.x_pi[0], mb.first)
        vout, _, aux_v = self.value.forward_sequence(mb.obs, mb.x_v[0], mb.first)
        v = self._scalar_value(vout, aux_v)
        valid = mb.valid
        logp = pout.log_prob(mb.actions)
        pg, dpg = clipped_surrogate(logp, mb.logp, mb.advantages, p.clip, valid)
        vl, dv = value_loss(v, mb.returns, valid)
        ent = (pout.entropy() * valid).sum() / valid.sum().clamp_min(1)
        reg = torch.zeros(())
        if self.spec.regularizer:
            reg = self.policy.regularizer(aux_pi) + self.value.regularizer(aux_v)
        loss = pg + vl + p.reg_alpha * reg - p.ent_coef * ent
        coef, nan = self.imitation_coef(), torch.full((), float("nan"))
        il, al, agree = torch.zeros(()), torch.zeros(()), nan
        if mb.teacher is not None and coef > 0:
            il, dil = attention_imitation(aux_pi.xi, mb.teacher, valid)
            agree = dil["agreement"]
        if mb.teacher_action is not None and coef > 0:
            al, _ = action_imitation(pout.mean, mb.teacher_action, valid, self.cfg.env.v_max)
        if coef > 0:
            loss = loss + coef * (il + al)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        gn_pi = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), p.max_grad_norm)
        gn_v = torch.nn.utils.clip_grad_norm_(self.value.parameters(), p.max_grad_norm)
        self.opt.step()
        return {
            "policy_loss": pg.item(), "value_loss": vl.item(), "regularizer": reg.item(),
            "entropy": ent.item(), "grad_norm_policy": gn_pi.item(), "grad_norm_value": gn_v.item(),
            "approx_kl": dpg["approx_kl"].item(), "clip_frac": dpg["clip_frac"].item(),
            "explained_variance": dv["explained_variance"].item(),
            "action_std": pout.std.mean().item(), "imitation_coef": coef,
            "imitation_loss": il.item(), "action_imitation_loss": al.item(),
            "teacher_agreement": agree.item(),
        }  # fmt: skip


def _means(logs: dict[str, list[float]]) -> dict[str, float]:
    return {k: sum(v) / len(v) for k, v in logs.items()}
