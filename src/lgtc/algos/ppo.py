"""IPPO / LGTC-IPPO / MOMAPPO training on the batched environment (paper §III.C, Table I).

Decentralized training and execution: parameters are shared across agents, but each agent's
advantage and value come from its own reward (IPPO). Policy and value are two networks of one
architecture with separate parameters. The recurrent LGTC state is handled by stored states
and BPTT over sequence chunks (see ``lgtc.algos.buffer``).
"""

from __future__ import annotations

import time

import torch

from lgtc.algos.buffer import Rollout, chunk_obs, select_seqs, stack_obs, to_chunks
from lgtc.algos.config import TrainConfig
from lgtc.algos.losses import clipped_surrogate, normalize_advantages, value_loss
from lgtc.algos.returns import gae
from lgtc.checkpoint import optimizer_from_flat, optimizer_to_flat, prefixed, unprefixed
from lgtc.env import TERMS, ResourceEnv
from lgtc.models import LGTCNet, clip_velocity


class EpisodeStats:
    """Running per-env episode sums (return and each reward term, mean over agents) and the
    figures of the episodes finished since the last ``pop``."""

    def __init__(self, B: int) -> None:
        self.ret = torch.zeros(B)  # [B] running return, mean over agents
        self.terms = torch.zeros(len(TERMS), B)  # [terms, B] running sums per reward term
        self.finished: list[dict[str, float]] = []

    def add(self, reward: torch.Tensor, info: dict) -> None:
        self.ret += reward.mean(-1)
        self.terms += torch.stack([info["terms"][k].mean(-1) for k in TERMS])

    def finish(self, done: torch.Tensor, info: dict, env: ResourceEnv) -> None:
        for b in done.nonzero().squeeze(-1).tolist():
            row = {"episode_return": self.ret[b].item(), "demand_satisfied": info["demand_satisfied"][b].item(),
                   "collisions": float(env.collisions[b].item())}  # fmt: skip
            row.update({f"ep_{k}": self.terms[t, b].item() for t, k in enumerate(TERMS)})
            self.finished.append(row)
        self.ret[done] = 0.0
        self.terms[:, done] = 0.0

    def pop(self) -> dict[str, float]:
        out: dict[str, float] = {}
        if self.finished:
            n = len(self.finished)
            out = {k: sum(r[k] for r in self.finished) / n for k in self.finished[0]}
            out["episodes"] = float(n)
        self.finished = []
        return out


class PPOTrainer:
    """Owns the environments, the two networks, the optimizer and every RNG of a run."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        p = cfg.ppo
        torch.manual_seed(cfg.seed)
        mcfg = cfg.model_config
        self.policy = LGTCNet(mcfg, "policy")
        self.value = LGTCNet(mcfg, "vector_value" if cfg.algo == "momappo" else "value")
        self.opt = torch.optim.Adam(
            [{"params": self.policy.parameters()}, {"params": self.value.parameters()}], lr=p.lr
        )
        self.env = ResourceEnv(cfg.env, batch_size=p.num_envs, seed=cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed + 7919)
        B, N = p.num_envs, cfg.env.n_agents
        self.obs = self.env.observe()
        self.x_pi = self.policy.initial_state(B, N)
        self.x_v = self.value.initial_state(B, N)
        self.first = torch.ones(B, dtype=torch.bool)
        self.update_idx = 0
        self.env_steps = 0
        self.stats = EpisodeStats(B)

    # ------------------------------------------------------------------ state
    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict]:
        """Everything the run depends on, for an exact resume: weights, Adam moments, RNG
        states, the environments' state and the recurrent team states."""
        opt_t, opt_meta = optimizer_to_flat(self.opt)
        t = {
            **prefixed("policy", self.policy.state_dict()),
            **prefixed("value", self.value.state_dict()),
            **prefixed("opt", opt_t),
            **prefixed("env", self.env.state_dict()),
            "trainer.gen": self.gen.get_state(),
            "trainer.torch_rng": torch.get_rng_state(),
            "trainer.x_pi": self.x_pi,
            "trainer.x_v": self.x_v,
            "trainer.first": self.first,
            "trainer.ep_ret": self.stats.ret,
            "trainer.ep_terms": self.stats.terms,
        }
        return t, {"optimizer": opt_meta}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.policy.load_state_dict(unprefixed("policy", tensors))
        self.value.load_state_dict(unprefixed("value", tensors))
        optimizer_from_flat(self.opt, unprefixed("opt", tensors), meta["optimizer"])
        self.env.load_state_dict(unprefixed("env", tensors))
        self.gen.set_state(tensors["trainer.gen"])
        torch.set_rng_state(tensors["trainer.torch_rng"])
        self.x_pi, self.x_v = tensors["trainer.x_pi"], tensors["trainer.x_v"]
        self.first, self.stats.ret = tensors["trainer.first"], tensors["trainer.ep_ret"]
        self.stats.terms = tensors["trainer.ep_terms"]
        self.obs = self.env.observe()

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def collect(self) -> Rollout:
        """Roll the policy out for ``rollout_len`` steps of every environment."""
        with self.policy.frozen(), self.value.frozen():
            return self._collect(self.cfg.ppo.rollout_len)

    def _collect(self, T: int) -> Rollout:
        p, env = self.cfg.ppo, self.env
        seq, acts, logps, vals, rews, terms, truncs, firsts = [], [], [], [], [], [], [], []
        xs_pi, xs_v, final_v = [], [], []
        for _ in range(T):
            obs = self.obs
            seq.append(obs)
            xs_pi.append(self.x_pi)
            xs_v.append(self.x_v)
            firsts.append(self.first)
            pout, x_pi, _ = self.policy(obs, self.x_pi)
            v, x_v = self._value(obs, self.x_v)
            z = pout.mean + pout.std * torch.randn(pout.mean.shape, generator=self.gen)
            logps.append(pout.log_prob(z))
            acts.append(z)
            vals.append(v)
            obs, r, term, trunc, info = env.step(clip_velocity(z, self.cfg.env.v_max))
            rews.append(r)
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
        self.env_steps += T * p.num_envs
        stacked = stack_obs(seq)
        return Rollout(
            obs=stacked, actions=torch.stack(acts), logp=torch.stack(logps), values=values,
            next_values=next_values, rewards=torch.stack(rews), terminated=torch.stack(terms),
            truncated=torch.stack(truncs), first=torch.stack(firsts), valid=stacked.active,
            x_pi=torch.stack(xs_pi), x_v=torch.stack(xs_v),
        )  # fmt: skip

    def _scalar_value(self, out: torch.Tensor, aux) -> torch.Tensor:
        """``[.., N]`` per-agent value. MOMAPPO: the vector critic ``[.., N, M]`` (one value per
        consumer) is combined by the critic's own attention weights ``Xi [.., N, M]``, and this
        weighted sum is what the scalar return trains (paper §IV)."""
        return (out * aux.xi).sum(-1) if self.cfg.algo == "momappo" else out

    def _value(self, obs, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, x_next, aux = self.value(obs, x)
        return self._scalar_value(out, aux), x_next

    # ------------------------------------------------------------------ update
    def update(self, ro: Rollout) -> dict[str, float]:
        p = self.cfg.ppo
        L = p.chunk_len
        term, trunc = ro.terminated.unsqueeze(-1), ro.truncated.unsqueeze(-1)  # [T, B, 1]
        adv, ret = gae(ro.rewards, ro.values, ro.next_values, term, trunc, p.gamma, p.lam)
        if p.norm_adv:
            adv = normalize_advantages(adv, ro.valid)
        obs_c = chunk_obs(ro.obs, L)
        a_c, lp_c, adv_c, ret_c = (to_chunks(t, L) for t in (ro.actions, ro.logp, adv, ret))
        valid_c, first_c = to_chunks(ro.valid, L), to_chunks(ro.first, L)
        x0_pi = to_chunks(ro.x_pi, L)[0]  # [C B, N, F] stored state at each chunk start
        x0_v = to_chunks(ro.x_v, L)[0]
        n_seq = first_c.shape[1]
        logs: dict[str, list[float]] = {}
        stop = False
        for _ in range(p.epochs):
            perm = torch.randperm(n_seq, generator=self.gen)
            for start in range(0, n_seq, p.batch_size):
                idx = perm[start : start + p.batch_size]
                d = self._minibatch(select_seqs(obs_c, idx), a_c[:, idx], lp_c[:, idx], adv_c[:, idx],
                                    ret_c[:, idx], valid_c[:, idx], first_c[:, idx], x0_pi[idx], x0_v[idx])  # fmt: skip
                for k, v in d.items():
                    logs.setdefault(k, []).append(v)
                if p.target_kl is not None and d["approx_kl"] > p.target_kl:
                    stop = True
                    break
            if stop:
                break
        self.update_idx += 1
        return {k: sum(v) / len(v) for k, v in logs.items()}

    def _minibatch(
        self, obs, act, logp_old, adv, ret, valid, first, x0_pi, x0_v
    ) -> dict[str, float]:
        p = self.cfg.ppo
        pout, _, aux_pi = self.policy.forward_sequence(obs, x0_pi, first)
        vout, _, aux_v = self.value.forward_sequence(obs, x0_v, first)
        v = self._scalar_value(vout, aux_v)
        logp = pout.log_prob(act)
        pg, dpg = clipped_surrogate(logp, logp_old, adv, p.clip, valid)
        vl, dv = value_loss(v, ret, valid)
        ent = (pout.entropy() * valid).sum() / valid.sum().clamp_min(1)
        reg = torch.zeros(())
        if self.cfg.algo == "lgtc-ippo":
            reg = self.policy.regularizer(aux_pi) + self.value.regularizer(aux_v)
        loss = pg + vl + p.reg_alpha * reg - p.ent_coef * ent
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
            "action_std": pout.std.mean().item(),
        }  # fmt: skip

    def iterate(self) -> dict[str, float]:
        """One rollout and one update; returns the logged figures."""
        t0 = time.perf_counter()
        ro = self.collect()
        t1 = time.perf_counter()
        logs = self.update(ro)
        t2 = time.perf_counter()
        logs.update(self.stats.pop())
        logs.update(
            update=float(self.update_idx), env_steps=float(self.env_steps),
            mean_reward=ro.rewards.mean().item(),
            rollout_s=t1 - t0, update_s=t2 - t1,
            steps_per_s=self.cfg.ppo.rollout / max(t2 - t0, 1e-9),
        )  # fmt: skip
        return logs
