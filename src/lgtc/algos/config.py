"""Configuration of training: the PPO family and the SAC baselines (paper §III.C, §IV, Table I)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lgtc.env.config import EnvConfig
from lgtc.models.config import ModelConfig
from lgtc.validation import is_int as _is_int
from lgtc.validation import is_number as _real
from lgtc.validation import requirer

ALGOS = ("lgtc-ippo", "ippo", "momappo", "vdn-sac", "qmix-sac")
SAC_ALGOS = ("vdn-sac", "qmix-sac")


_require = requirer("PPOConfig")
_require_sac = requirer("SACConfig")


@dataclass(frozen=True)
class PPOConfig:
    """IPPO hyper-parameters; defaults are Table I's where the paper gives them."""

    total_steps: int = 1_000_000
    """Training budget in environment transitions (one transition = one env step of one env)."""
    num_envs: int = 32
    """B, environments stepped together during the rollout."""
    rollout: int = 6144
    """Transitions collected per update, over all environments (Table I: 6144)."""
    batch_size: int = 64
    """Sequence chunks per minibatch (Table I: 64); each chunk is ``chunk_len`` steps of one
    environment with all its agents."""
    chunk_len: int = 8
    """Length of the BPTT chunks through the recurrent LGTC state (stored state at the start)."""
    epochs: int = 4
    """Passes over the rollout per update (Table I: 4)."""
    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """GAE lambda."""
    clip: float = 0.2
    """PPO clipping epsilon."""
    lr: float = 2e-4
    """Adam learning rate (both networks)."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip, applied to each network separately."""
    reg_alpha: float = 0.1
    """alpha of the contractivity regularizer alpha * Pi (LGTC-IPPO only)."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient (Table I: none for the PPO family)."""
    norm_adv: bool = True
    """Normalize advantages over the rollout (valid samples only)."""
    target_kl: float | None = None
    """If set, stop an update's epochs early once the approximate KL exceeds it."""

    def __post_init__(self) -> None:
        for name in ("total_steps", "num_envs", "rollout", "batch_size", "chunk_len", "epochs"):
            v = getattr(self, name)
            _require(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1,
                name,
                "an integer >= 1",
                v,
            )
        _require(
            self.rollout % self.num_envs == 0,
            "rollout",
            f"a multiple of num_envs={self.num_envs}",
            self.rollout,
        )
        _require(
            self.rollout_len % self.chunk_len == 0,
            "chunk_len",
            f"a divisor of rollout / num_envs = {self.rollout_len}",
            self.chunk_len,
        )
        for name in ("gamma", "lam"):
            v = getattr(self, name)
            _require(math.isfinite(v) and 0 <= v <= 1, name, "a number in [0, 1]", v)
        for name in ("clip", "lr", "max_grad_norm"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v > 0, name, "a finite number > 0", v)
        for name in ("reg_alpha", "ent_coef"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, name, "a finite number >= 0", v)
        _require(
            self.target_kl is None or (math.isfinite(self.target_kl) and self.target_kl > 0),
            "target_kl",
            "None or a finite number > 0",
            self.target_kl,
        )

    @property
    def rollout_len(self) -> int:
        """Steps per environment in one rollout."""
        return self.rollout // self.num_envs

    @property
    def n_chunks(self) -> int:
        """Sequence chunks per rollout."""
        return self.rollout // self.chunk_len

    @property
    def n_updates(self) -> int:
        """Updates needed to reach ``total_steps`` (the last may overshoot by < one rollout)."""
        return -(-self.total_steps // self.rollout)


@dataclass(frozen=True)
class SACConfig:
    """VDN-SAC / QMIX-SAC hyper-parameters (paper §IV, Table I's VDN/QMIX column).

    The run length, the number of environments and the iteration size (transitions per
    ``iterate()``, i.e. per logged row and checkpoint unit) are ``TrainConfig.ppo``'s
    ``total_steps``, ``num_envs`` and ``rollout``: the runner reads them for every algorithm.
    """

    buffer_size: int = 20_000
    """Replay capacity in transitions; one transition is one env step of one environment with
    all its agents (Table I: 20000)."""
    batch_size: int = 256
    """Transitions per gradient step (Table I: 256)."""
    grad_steps: int = 1
    """Gradient steps after each batched environment step, i.e. per ``num_envs`` transitions
    (Table I: 1 epoch)."""
    learning_starts: int = 2048
    """Transitions in the buffer before the first gradient step (actions until then are sampled
    from the initial policy)."""
    gamma: float = 0.99
    """Discount factor."""
    lr: float = 2e-4
    """Adam learning rate of the actor, the critics and the mixer (Table I: 2e-4)."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip, applied to the actor and to the critics + mixer separately."""
    polyak: float = 0.005
    """tau of the target update theta_t <- (1 - tau) theta_t + tau theta (Table I: 0.005)."""
    alpha: float = 0.01
    """Entropy coefficient (temperature) of the soft Q targets and the actor (Table I: 0.01);
    the initial value when ``auto_alpha``."""
    auto_alpha: bool = False
    """If True, tune the temperature towards ``target_entropy`` (Haarnoja et al. 2018b);
    [choice] False: Table I's fixed coefficient."""
    target_entropy: float | None = None
    """Per-agent entropy target of ``auto_alpha``; None: -dim (minus the action dimension)."""
    mix_hidden: tuple[int, ...] = (32, 32)
    """Widths of the QMIX monotonic mixing network (Table I: MIX [32, 32])."""
    mix_hyper_hidden: int = 64
    """Hidden width of the hypernetworks that produce the mixing weights from the state."""

    def __post_init__(self) -> None:
        for name in ("buffer_size", "batch_size", "grad_steps", "mix_hyper_hidden"):
            v = getattr(self, name)
            _require_sac(_is_int(v) and v >= 1, name, "an integer >= 1", v)
        _require_sac(
            _is_int(self.learning_starts) and self.learning_starts >= 0,
            "learning_starts",
            "an integer >= 0",
            self.learning_starts,
        )
        _require_sac(
            self.learning_starts <= self.buffer_size,
            "learning_starts",
            f"an integer <= buffer_size={self.buffer_size}",
            self.learning_starts,
        )
        _require_sac(
            _real(self.gamma) and 0 <= self.gamma <= 1, "gamma", "a number in [0, 1]", self.gamma
        )
        for name in ("lr", "max_grad_norm"):
            v = getattr(self, name)
            _require_sac(_real(v) and v > 0, name, "a finite number > 0", v)
        _require_sac(
            _real(self.polyak) and 0 < self.polyak <= 1, "polyak", "a number in (0, 1]", self.polyak
        )
        _require_sac(
            _real(self.alpha) and self.alpha >= 0, "alpha", "a finite number >= 0", self.alpha
        )
        _require_sac(
            not self.auto_alpha or self.alpha > 0, "alpha", "> 0 when auto_alpha", self.alpha
        )
        _require_sac(
            isinstance(self.auto_alpha, bool), "auto_alpha", "True or False", self.auto_alpha
        )
        _require_sac(
            self.target_entropy is None or _real(self.target_entropy),
            "target_entropy",
            "None or a finite number",
            self.target_entropy,
        )
        _require_sac(
            isinstance(self.mix_hidden, tuple)
            and len(self.mix_hidden) >= 1
            and all(_is_int(h) and h >= 1 for h in self.mix_hidden),
            "mix_hidden",
            "a non-empty tuple of integers >= 1",
            self.mix_hidden,
        )


@dataclass(frozen=True)
class TrainConfig:
    """A training run: algorithm, task, network and PPO settings."""

    algo: str = "lgtc-ippo"
    """'lgtc-ippo' (LGTC network + regularizer), 'ippo' (consensus-free network), 'momappo'
    (consensus-free network with a vector critic, one value per consumer), 'vdn-sac' or
    'qmix-sac' (consensus-free tanh-squashed actor, per-agent soft Q mixed by a sum or QMIX)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The task."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Network architecture; its ``variant`` is set from ``algo`` (see ``model_config``)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyper-parameters (for the SAC algorithms: only total_steps, num_envs, rollout)."""
    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyper-parameters (vdn-sac, qmix-sac only)."""
    seed: int = 0
    """Seed of parameters, environments and action sampling."""
    run_dir: str = "runs/lgtc-ippo"
    """Output directory: logs, checkpoints, config."""
    checkpoint_every: int = 10
    """Write a checkpoint every this many updates (and at the end)."""
    threads: int = 0
    """torch intra-op threads (0: leave torch's default)."""
    tensorboard: bool = True
    """Write TensorBoard event files under run_dir/tb."""
    progress: bool = True
    """Show a progress bar."""
    max_minutes: float | None = None
    """Wall-clock cap: stop after the update that crosses it (with a checkpoint); None: none."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(
                f"TrainConfig.algo={self.algo!r} is invalid: accepted values are {ALGOS}"
            )
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 1:
            raise ValueError(
                f"TrainConfig.checkpoint_every={self.checkpoint_every!r} is invalid: accepted values are integers >= 1"
            )
        if not isinstance(self.threads, int) or self.threads < 0:
            raise ValueError(
                f"TrainConfig.threads={self.threads!r} is invalid: accepted values are integers >= 0"
            )
        if self.max_minutes is not None and not (
            math.isfinite(self.max_minutes) and self.max_minutes > 0
        ):
            raise ValueError(
                f"TrainConfig.max_minutes={self.max_minutes!r} is invalid: accepted values are None or a number > 0"
            )
        if not isinstance(self.sac, SACConfig):
            raise ValueError(
                f"TrainConfig.sac={self.sac!r} is invalid: accepted values are a SACConfig"
            )
        if self.model.dim != self.env.dim or self.model.n_kinds != self.env.n_kinds:
            raise ValueError(
                f"TrainConfig.model (dim={self.model.dim}, n_kinds={self.model.n_kinds}) must match "
                f"env (dim={self.env.dim}, n_kinds={self.env.n_kinds})"
            )

    @property
    def tanh_squash(self) -> bool:
        """Whether the policy's action is ``clip_velocity(v_max tanh(z))`` (SAC) rather than
        ``clip_velocity(z)`` (PPO family)."""
        return self.algo in SAC_ALGOS

    @property
    def model_config(self) -> ModelConfig:
        """The network config with the variant the algorithm needs ('lgtc' for lgtc-ippo,
        the consensus-free 'ippo' for every baseline, the SAC actor included)."""
        from dataclasses import replace

        variant = "lgtc" if self.algo == "lgtc-ippo" else "ippo"
        return replace(self.model, variant=variant, v_max=self.env.v_max)
