"""The sections of a training config (paper §III.C, §IV, Table I): the run (``RunConfig``,
every trainer), the PPO family's hyper-parameters (``PPOConfig``) and the SAC baselines'
(``SACConfig``), and the algorithm section (``Method``): a union tagged by the trainer,
``PPOMethod`` (a PPO method with its ``PPOConfig``) or ``SACMethod`` (a SAC method with its
``SACConfig``), so that a config holds the section its method reads and no other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Literal, Union

import tyro

from lgtc.algos.registry import ALGOS
from lgtc.validation import DEVICE_VALUES, is_device_name, requirer, resolve_device
from lgtc.validation import is_int as _is_int
from lgtc.validation import is_number as _real

if TYPE_CHECKING:
    import torch

_require_run = requirer("RunConfig")
_require = requirer("PPOConfig")
_require_sac = requirer("SACConfig")
_require_train = requirer("TrainConfig")
_require_method = requirer("TrainConfig.method")

#: What a guided student imitates (``PPOConfig.imitation_target``).
IMITATION_TARGETS = ("consumer", "action", "both")
#: Teachers of ``TrainConfig.teacher``.
TEACHERS = ("expert",)


@dataclass(frozen=True)
class RunConfig:
    """Length and batching of a run, the same for every trainer."""

    total_steps: int = 1_000_000
    """Training budget in environment transitions (one transition = one env step of one env)."""
    num_envs: int = 128
    """B, environments stepped together (Table I's layout: 32). The SAC trainer makes
    ``sac.grad_steps`` gradient steps per batched step, i.e. per ``num_envs`` transitions."""
    iteration_steps: int = 6144
    """Transitions per iteration, over all environments: one logged row, the unit of
    checkpoints and of ``train``'s ``on_iteration`` hook. For PPO it is the rollout of one
    update (Table I: 6144)."""
    device: str = "cpu"
    """Where the trainer's tensors live: the environments, the networks, the rollout buffer
    or the replay buffer, the losses and the teacher's labels. 'cpu', 'cuda', 'cuda:k' or
    'auto' (cuda when ``torch.cuda.is_available()``, else cpu; resolved when the trainer is
    built, so a config says 'auto' on any machine). The Eq. QP solver (numba) and the
    expert's QPs run on the CPU whatever the device, and the random draws (action noise,
    minibatch order, replay indices) come from CPU generators, so 'auto' on a machine
    without CUDA trains bit for bit as 'cpu'. Checkpoints hold CPU tensors. Configs written
    before this field load as 'cpu'."""

    def __post_init__(self) -> None:
        for name in ("total_steps", "num_envs", "iteration_steps"):
            v = getattr(self, name)
            _require_run(_is_int(v) and v >= 1, name, "an integer >= 1", v)
        _require_run(is_device_name(self.device), "device", DEVICE_VALUES, self.device)
        _require_run(
            self.iteration_steps % self.num_envs == 0,
            "iteration_steps",
            f"a multiple of num_envs={self.num_envs}",
            self.iteration_steps,
        )

    def torch_device(self) -> torch.device:
        """``device`` on this machine (``lgtc.validation.resolve_device``: 'auto' resolved);
        a ``ValueError`` naming the field where it is not there (CUDA asked, none present)."""
        try:
            return resolve_device(self.device)
        except ValueError as e:
            raise ValueError(f"RunConfig.{e}") from None

    @property
    def steps_per_env(self) -> int:
        """Steps of each environment in one iteration."""
        return self.iteration_steps // self.num_envs

    @property
    def n_iterations(self) -> int:
        """Iterations needed to reach ``total_steps`` (the last may overshoot by less than one)."""
        return -(-self.total_steps // self.iteration_steps)


@dataclass(frozen=True)
class PPOConfig:
    """IPPO hyper-parameters. Defaults are ``TrainConfig()``'s (docs/experiments/recipes.md);
    Table I's values
    are noted per field and are ``lgtc.algos.presets.PAPER``'s. The rollout
    of an update is ``RunConfig.iteration_steps`` transitions."""

    batch_size: int = 128
    """Sequence chunks per minibatch (Table I: 64); each chunk is ``chunk_len`` steps of one
    environment with all its agents."""
    chunk_len: int = 8
    """Length of the BPTT chunks through the recurrent LGTC state (stored state at the start)."""
    epochs: int = 1
    """Passes over the rollout per update (Table I: 4)."""
    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """GAE lambda."""
    clip: float = 0.2
    """PPO clipping epsilon."""
    lr: float = 1e-3
    """Adam learning rate (both networks; Table I: 2e-4)."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip, applied to each network separately."""
    reg_alpha: float = 0.1
    """alpha of the contractivity regularizer alpha * Pi (methods with ``regularizer``)."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient (Table I: none for the PPO family)."""
    norm_adv: bool = True
    """Normalize advantages over the rollout (valid samples only)."""
    target_kl: float | None = None
    """If set, stop an update's epochs early once the approximate KL exceeds it."""
    imitation_coef: float = 1.0
    """With ``TrainConfig.teacher``: the initial weight of the imitation term (the attention's
    cross-entropy on the teacher's consumer) added to the PPO loss."""
    imitation_target: str = "consumer"
    """With ``TrainConfig.teacher``: what the student imitates: 'consumer' (the attention's
    cross-entropy on the teacher's consumer), 'action' (the policy mean's squared error to the
    expert's velocity, moving and still steps weighted equally: ``losses.action_imitation``)
    or 'both' (their sum). 'action' runs the expert, with its joint avoidance QP, at every
    rollout step while the weight is above 0."""
    imitation_steps: int = 300_000
    """With ``TrainConfig.teacher``: environment steps over which the imitation weight decays
    linearly to 0; from then on the loss is the paper's PPO loss."""
    imitation_event_extra: float = 0.0
    """With ``TrainConfig.teacher``: extra weight of the imitation loss measured on the steps
    after an episode's event only (``EnvConfig.event_kinds``): the term becomes
    ``coef (L + extra L_after)``. 0: every step alike."""
    anneal_lr: bool = False
    """Decay the learning rate linearly from ``lr`` to 0 over the run's iterations
    (``run.n_iterations``; iteration k uses ``lr (1 - k / n)``). Table I: constant."""

    def __post_init__(self) -> None:
        for name in ("batch_size", "chunk_len", "epochs"):
            v = getattr(self, name)
            _require(_is_int(v) and v >= 1, name, "an integer >= 1", v)
        for name in ("gamma", "lam"):
            v = getattr(self, name)
            _require(math.isfinite(v) and 0 <= v <= 1, name, "a number in [0, 1]", v)
        for name in ("clip", "lr", "max_grad_norm"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v > 0, name, "a finite number > 0", v)
        for name in ("reg_alpha", "ent_coef", "imitation_event_extra"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, name, "a finite number >= 0", v)
        _require(isinstance(self.anneal_lr, bool), "anneal_lr", "True or False", self.anneal_lr)
        _require(
            _real(self.imitation_coef) and self.imitation_coef >= 0,
            "imitation_coef",
            "a finite number >= 0",
            self.imitation_coef,
        )
        _require(
            self.imitation_target in IMITATION_TARGETS,
            "imitation_target",
            f"one of {IMITATION_TARGETS}",
            self.imitation_target,
        )
        _require(
            _is_int(self.imitation_steps) and self.imitation_steps >= 1,
            "imitation_steps",
            "an integer >= 1",
            self.imitation_steps,
        )
        _require(
            self.target_kl is None or (math.isfinite(self.target_kl) and self.target_kl > 0),
            "target_kl",
            "None or a finite number > 0",
            self.target_kl,
        )


@dataclass(frozen=True)
class SACConfig:
    """VDN-SAC / QMIX-SAC hyper-parameters (paper §IV, Table I's VDN/QMIX column). The run
    length and the number of environments are ``RunConfig``'s."""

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


#: The methods of each trainer, in ``ALGOS`` order.
PPO_ALGOS = tuple(n for n, s in ALGOS.items() if s.trainer == "ppo")
SAC_ALGOS = tuple(n for n, s in ALGOS.items() if s.trainer == "sac")


@dataclass(frozen=True)
class PPOMethod:
    """The PPO methods (``lgtc train ppo ...``, the default section): ``--algo`` and the PPO
    hyper-parameters ``--ppo.*``; a ``--sac.*`` flag is refused here."""

    algo: Literal[PPO_ALGOS] = "lgtc-ippo"  # type: ignore[valid-type]
    """The method: 'lgtc-ippo' (LGTC network + regularizer), 'ippo' (consensus-free network)
    or 'momappo' (consensus-free network with a vector critic, one value per consumer)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyper-parameters."""

    def __post_init__(self) -> None:
        _require_method(
            self.algo in PPO_ALGOS,
            "algo",
            f"one of {PPO_ALGOS} (the sac methods {SAC_ALGOS} are `lgtc train sac --algo ..`)",
            self.algo,
        )
        _require_method(isinstance(self.ppo, PPOConfig), "ppo", "a PPOConfig", self.ppo)


@dataclass(frozen=True)
class SACMethod:
    """The SAC baselines (``lgtc train sac ...``): ``--algo`` and the SAC hyper-parameters
    ``--sac.*``; a ``--ppo.*`` flag is refused here."""

    algo: Literal[SAC_ALGOS] = "vdn-sac"  # type: ignore[valid-type]
    """The method: 'vdn-sac' or 'qmix-sac' (consensus-free tanh-squashed actor, per-agent soft
    Q mixed by a sum or by QMIX)."""
    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyper-parameters."""

    def __post_init__(self) -> None:
        _require_method(
            self.algo in SAC_ALGOS,
            "algo",
            f"one of {SAC_ALGOS} (the ppo methods {PPO_ALGOS} are `lgtc train ppo --algo ..`)",
            self.algo,
        )
        _require_method(isinstance(self.sac, SACConfig), "sac", "a SACConfig", self.sac)


#: The algorithm section, a union tagged by the trainer: on the command line the subcommands
#: ``ppo`` (the default; its flags may be given without naming it) and ``sac``.
Method = Annotated[
    Union[  # noqa: UP007 (tyro reads the members' Annotated subcommand names)
        Annotated[PPOMethod, tyro.conf.subcommand("ppo")],
        Annotated[SACMethod, tyro.conf.subcommand("sac")],
    ],
    tyro.conf.arg(name=""),
]


def method_of(
    method: PPOMethod | SACMethod | None,
    algo: str | None = None,
    ppo: PPOConfig | None = None,
    sac: SACConfig | None = None,
) -> PPOMethod | SACMethod:
    """The method section from the keywords of the flat layout (``algo``, ``ppo``, ``sac``)
    over ``method``: ``algo`` picks the trainer; the section of the other trainer is not
    read (the flat layout carried both)."""
    cur = method if method is not None else PPOMethod()
    algo = cur.algo if algo is None else algo
    _require_train(algo in ALGOS, "algo", f"one of {tuple(ALGOS)}", algo)
    if ALGOS[algo].trainer == "ppo":
        keep = cur.ppo if isinstance(cur, PPOMethod) else PPOConfig()
        return PPOMethod(algo, keep if ppo is None else ppo)
    keep_sac = cur.sac if isinstance(cur, SACMethod) else SACConfig()
    return SACMethod(algo, keep_sac if sac is None else sac)
