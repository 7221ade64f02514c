"""VDN-SAC and QMIX-SAC: soft actor-critic with per-agent soft Q functions (paper §IV, Table I).

Actor: ``LGTCNet(cfg, "policy")`` of the consensus-free 'ippo' variant, parameters shared by
the agents; its Gaussian ``N(mean, std)`` is over a pre-squash ``z`` and the action is
``u = clip_velocity(v_max tanh(z))`` with the log-probability of the squash's change of
variables (``PolicyOutput.squashed_sample``, where that maths lives). The critics see the
action ``u`` actually sent to the environment, and the actor's gradient flows through the
clip.

Critics: twin per-agent soft ``Q_i(z_i, a_i)`` (``lgtc.models.critics.SoftQNet``), parameters
shared across agents; the mixer is the method's (``AlgoSpec.mixer``: a sum or QMIX).

Targets and losses (one gradient step = a critic step, an actor step, then the polyak update):

- ``y = r + gamma (1 - terminated) (MIX_t(s', min_j Q_t^j(s', a')) - alpha sum_i log pi(a'_i|s'))``
  with ``a' ~ pi(.|s')``. [choice] The per-agent minimum over the twins goes through the target
  mixer; the entropy term is *outside* the mixer: the joint policy is a product of the agents'
  policies, so its entropy is the sum of theirs (for VDN both placements coincide).
  Truncation bootstraps (``truncated`` is ignored here); termination does not.
- Critic: ``sum_j E[(MIX(s, Q^j(s, a)) - y)^2]``; one mixer (and its target) serves both twins.
- Actor [choice]: through the mixer, ``E[(alpha sum_i log pi(a_i|s) - MIX(s, min_j Q^j(s, a))) /
  N_active]``, ``a ~ pi`` reparameterized; for VDN this is the per-agent mean of
  ``alpha log pi_i - Q_i``; for QMIX the centralized mixer does the credit assignment.
- Targets: ``theta_t <- (1 - tau) theta_t + tau theta`` after every gradient step (tau 0.005).

Schedule: ``collect`` is one batched step of the ``run.num_envs`` environments (the runner
calls it ``run.steps_per_env`` times per iteration); each is followed by ``update``: once the
buffer holds ``learning_starts`` transitions, ``sac.grad_steps`` gradient steps (Table I's "1
epoch": one gradient step per batched env step, i.e. per ``num_envs`` transitions).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch
from torch import nn

from lgtc.algos.config import TrainConfig
from lgtc.algos.losses import masked_mean
from lgtc.algos.mixers import global_state, make_mixer
from lgtc.algos.registry import team_reward
from lgtc.algos.replay import ReplayBatch, ReplayBuffer
from lgtc.algos.trainer import EpisodeStats
from lgtc.checkpoint import optimizer_from_flat, optimizer_to_flat, prefixed, unprefixed
from lgtc.env import ResourceEnv
from lgtc.models import LGTCNet, SoftQNet


# ---------------------------------------------------------------------- pure losses
def td_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    next_q_tot: torch.Tensor,
    next_logp_sum: torch.Tensor,
    gamma: float,
    alpha: float | torch.Tensor,
) -> torch.Tensor:
    """``y = r + gamma (1 - terminated) (Q_tot(s', a') - alpha sum_i log pi(a'_i|s'))``, all
    ``[b]``. A truncated transition is not terminal: pass ``terminated`` alone."""
    cont = 1.0 - terminated.to(reward.dtype)
    return reward + gamma * cont * (next_q_tot - alpha * next_logp_sum)


def soft_q_loss(
    q_tots: Sequence[torch.Tensor], target: torch.Tensor
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``sum_j mean((Q_tot^j - y)^2)`` over the twins; diagnostics ``q_mean`` (twin 1),
    ``target_mean`` and ``td_abs`` (mean |Q_tot^1 - y|)."""
    y = target.detach()
    loss = sum(((q - y) ** 2).mean() for q in q_tots)
    with torch.no_grad():
        diag = {
            "q_mean": q_tots[0].mean(),
            "target_mean": y.mean(),
            "td_abs": (q_tots[0] - y).abs().mean(),
        }
    return loss, diag  # type: ignore[return-value]


def actor_loss(
    logp: torch.Tensor, q_tot: torch.Tensor, valid: torch.Tensor, alpha: float | torch.Tensor
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``mean_b[(alpha sum_{i valid} log pi_i - Q_tot) / N_active]``; ``logp, valid [b, N]``,
    ``q_tot [b]``. Diagnostic ``entropy``: ``-mean log pi`` over valid agents."""
    m = valid.to(logp.dtype)
    n = m.sum(-1).clamp_min(1.0)
    loss = ((alpha * (logp * m).sum(-1) - q_tot) / n).mean()
    with torch.no_grad():
        diag = {"entropy": -masked_mean(logp, valid)}
    return loss, diag


def alpha_loss(
    log_alpha: torch.Tensor, logp: torch.Tensor, valid: torch.Tensor, target_entropy: float
) -> torch.Tensor:
    """Temperature loss ``-mean[log_alpha (log pi + H_target)]`` over valid agents."""
    return -masked_mean(log_alpha * (logp.detach() + target_entropy), valid)


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """``theta_t <- (1 - tau) theta_t + tau theta`` for every parameter (buffers copied)."""
    for pt, p in zip(target.parameters(), online.parameters(), strict=True):
        pt.mul_(1.0 - tau).add_(p, alpha=tau)
    for bt, b in zip(target.buffers(), online.buffers(), strict=True):
        bt.copy_(b)


@contextmanager
def _no_param_grad(module: nn.Module) -> Iterator[None]:
    """Gradients flow through ``module`` to its inputs but not into its parameters."""
    flags = [p.requires_grad for p in module.parameters()]
    for p in module.parameters():
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, f in zip(module.parameters(), flags):
            p.requires_grad_(f)


# ---------------------------------------------------------------------- trainer
class SACTrainer:
    """The ``Trainer`` of the 'sac' methods (``lgtc.algos.registry``): vdn-sac, qmix-sac.

    Owns the environments, the actor (``policy``), the twin critics and the mixer (``value``,
    a ``ModuleDict`` q1/q2/mixer), their targets (``target``), the optimizers, the replay
    buffer and every RNG of the run. Every tensor lives on ``run.device``; the generator
    (action and target noise, replay indices) is a CPU one, its draws moved there.
    """

    log_fields = (
        "q_loss", "actor_loss", "alpha", "q_mean", "target_mean", "td_abs", "entropy",
        "action_std", "grad_norm_policy", "grad_norm_value", "grad_steps", "buffer_size",
    )  # fmt: skip

    def __init__(self, cfg: TrainConfig) -> None:
        spec = cfg.spec
        if spec.trainer != "sac" or spec.mixer is None:
            raise ValueError(f"SACTrainer trains the 'sac' methods, got algo={cfg.algo!r}")
        self.cfg = cfg
        s = cfg.sac
        dev = self.device = cfg.run.torch_device()
        torch.manual_seed(cfg.seed)  # parameters drawn on the CPU, then moved: any device
        mcfg = cfg.model_config
        self.policy = LGTCNet(mcfg, "policy").to(dev)
        self.value = nn.ModuleDict(
            {
                "q1": SoftQNet(mcfg),
                "q2": SoftQNet(mcfg),
                "mixer": make_mixer(spec.mixer, cfg.env, s.mix_hidden, s.mix_hyper_hidden),
            }
        ).to(dev)
        self.target = copy.deepcopy(self.value).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.policy.parameters(), lr=s.lr)
        self.critic_opt = torch.optim.Adam(self.value.parameters(), lr=s.lr)
        self.log_alpha = torch.tensor(math.log(s.alpha) if s.alpha > 0 else -math.inf, device=dev)
        self.alpha_opt = None
        if s.auto_alpha:
            self.log_alpha.requires_grad_(True)
            self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=s.lr)
        self.target_entropy = (
            -float(cfg.env.dim) if s.target_entropy is None else float(s.target_entropy)
        )
        self.env = ResourceEnv(cfg.env, batch_size=cfg.run.num_envs, seed=cfg.seed, device=dev)
        self.gen = torch.Generator().manual_seed(cfg.seed + 7919)
        self.obs = self.env.observe()
        self.replay = ReplayBuffer(s.buffer_size, self.obs, cfg.env.dim, device=dev)
        self.iteration = 0
        self.env_steps = 0
        self.grad_steps = 0
        self.stats = EpisodeStats(cfg.run.num_envs, dev)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    # ------------------------------------------------------------------ state
    def _opts(self) -> dict[str, torch.optim.Optimizer]:
        opts = {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt}
        if self.alpha_opt is not None:
            opts["alpha_opt"] = self.alpha_opt
        return opts

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        """Weights (the actor under ``policy.``), targets, Adam moments, the replay buffer's
        contents, the environments' state and the RNG states: an exact resume."""
        t = {
            **prefixed("policy", self.policy.state_dict()),
            **prefixed("critic", self.value.state_dict()),
            **prefixed("target", self.target.state_dict()),
            **prefixed("env", self.env.state_dict()),
            **prefixed("replay", self.replay.state_tensors()),
            "trainer.gen": self.gen.get_state(),
            "trainer.torch_rng": torch.get_rng_state(),
            **prefixed("trainer", self.stats.state_tensors()),
            "trainer.log_alpha": self.log_alpha.detach().clone(),
            "trainer.grad_steps": torch.tensor(self.grad_steps),
        }
        meta = {}
        for name, opt in self._opts().items():
            ot, meta[name] = optimizer_to_flat(opt)
            t.update(prefixed(name, ot))
        return t, meta

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.policy.load_state_dict(unprefixed("policy", tensors))
        self.value.load_state_dict(unprefixed("critic", tensors))
        self.target.load_state_dict(unprefixed("target", tensors))
        for name, opt in self._opts().items():
            optimizer_from_flat(opt, unprefixed(name, tensors), meta[name])
        self.env.load_state_dict(unprefixed("env", tensors))
        self.replay.load_state_tensors(unprefixed("replay", tensors))
        self.gen.set_state(tensors["trainer.gen"])
        torch.set_rng_state(tensors["trainer.torch_rng"])
        self.stats.load_state_tensors(unprefixed("trainer", tensors))
        with torch.no_grad():
            self.log_alpha.copy_(tensors["trainer.log_alpha"])
        self.grad_steps = int(tensors["trainer.grad_steps"])
        self.obs = self.env.observe()

    # ------------------------------------------------------------------ acting
    def _noise(self, like: torch.Tensor) -> torch.Tensor:
        return torch.randn(like.shape, generator=self.gen, dtype=like.dtype).to(like.device)

    def status(self) -> dict[str, float]:
        return {"grad_steps": float(self.grad_steps), "buffer_size": float(len(self.replay))}

    @torch.no_grad()
    def collect(self) -> torch.Tensor:
        """Sample actions, step every environment, store the transitions; ``[B]`` team reward."""
        env, obs = self.env, self.obs
        pout = self.policy(obs)[0]
        u, _ = pout.squashed_sample(self._noise(pout.mean), self.cfg.env.v_max)
        nxt, r, term, trunc, info = env.step(u)
        rt = team_reward(r)
        self.replay.add(obs, u, rt, nxt, term, trunc)
        self.stats.add(r, info)
        done = term | trunc
        if done.any():
            self.stats.finish(done, info, env)
            nxt = env.reset_where(done)
        self.obs = nxt
        self.env_steps += env.B
        return rt

    # ------------------------------------------------------------------ learning
    def update(self, data: object = None) -> dict[str, float]:
        """After a batched step: ``sac.grad_steps`` gradient steps on replayed batches once the
        buffer holds ``learning_starts`` transitions (nothing before); their mean figures."""
        s = self.cfg.sac
        if len(self.replay) < max(s.learning_starts, 1):
            return {}
        acc: dict[str, list[float]] = {}
        for _ in range(s.grad_steps):
            for k, v in self.gradient_step(self.replay.sample(s.batch_size, self.gen)).items():
                acc.setdefault(k, []).append(v)
        return {k: sum(v) / len(v) for k, v in acc.items()}

    def gradient_step(self, batch: ReplayBatch) -> dict[str, float]:
        """One gradient step: critics (+ mixer), actor, temperature (if tuned), targets."""
        s, v_max = self.cfg.sac, self.cfg.env.v_max
        obs, nobs, alpha = batch.obs, batch.next_obs, self.alpha
        st, st_next = global_state(obs), global_state(nobs)
        with torch.no_grad():
            pn = self.policy(nobs)[0]
            a_n, logp_n = pn.squashed_sample(self._noise(pn.mean), v_max)
            tq = self.target
            q_n = torch.minimum(tq["q1"](nobs, a_n), tq["q2"](nobs, a_n))
            nmask = nobs.active
            y = td_target(
                batch.reward, batch.terminated, tq["mixer"](q_n, st_next, nmask),
                (logp_n * nmask).sum(-1), s.gamma, alpha,
            )  # fmt: skip
        mix = self.value["mixer"]
        q_tots = [mix(self.value[k](obs, batch.actions), st, batch.valid) for k in ("q1", "q2")]
        lq, dq = soft_q_loss(q_tots, y)
        self.critic_opt.zero_grad(set_to_none=True)
        lq.backward()
        gn_q = nn.utils.clip_grad_norm_(self.value.parameters(), s.max_grad_norm)
        self.critic_opt.step()

        pout = self.policy(obs)[0]
        a_pi, logp = pout.squashed_sample(self._noise(pout.mean), v_max)
        with _no_param_grad(self.value):
            q_pi = torch.minimum(self.value["q1"](obs, a_pi), self.value["q2"](obs, a_pi))
            q_tot_pi = mix(q_pi, st, batch.valid)
        la, da = actor_loss(logp, q_tot_pi, batch.valid, alpha)
        self.actor_opt.zero_grad(set_to_none=True)
        la.backward()
        gn_pi = nn.utils.clip_grad_norm_(self.policy.parameters(), s.max_grad_norm)
        self.actor_opt.step()
        if self.alpha_opt is not None:
            l_alpha = alpha_loss(self.log_alpha, logp, batch.valid, self.target_entropy)
            self.alpha_opt.zero_grad(set_to_none=True)
            l_alpha.backward()
            self.alpha_opt.step()
        polyak_update(self.target, self.value, s.polyak)
        self.grad_steps += 1
        return {
            "q_loss": lq.item(), "actor_loss": la.item(), "alpha": float(alpha),
            "q_mean": dq["q_mean"].item(), "target_mean": dq["target_mean"].item(),
            "td_abs": dq["td_abs"].item(), "entropy": da["entropy"].item(),
            "grad_norm_value": gn_q.item(), "grad_norm_policy": gn_pi.item(),
            "action_std": pout.std.mean().item(),
        }  # fmt: skip
