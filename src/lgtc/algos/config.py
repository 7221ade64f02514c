"""Configuration of training: the run, the PPO family and the SAC baselines (paper §III.C,
§IV, Table I).

``TrainConfig`` holds one section per concern: ``run`` (length and batching, read by every
trainer), ``ppo`` (read by the 'ppo' trainer only) and ``sac`` (read by the 'sac' trainer
only); which trainer a method uses is its row of ``lgtc.algos.registry.ALGOS``.
``load_train_config`` is the one place where stored configs are read (and older layouts
upgraded).
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field, replace
from typing import Annotated, Any, Literal, Union

import tyro

from lgtc.algos.loggers import LOGGERS
from lgtc.algos.registry import ALGOS, AlgoSpec
from lgtc.configio import from_dict
from lgtc.env.config import EnvConfig
from lgtc.models.config import ModelConfig
from lgtc.validation import is_int as _is_int
from lgtc.validation import is_number as _real
from lgtc.validation import requirer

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

    def __post_init__(self) -> None:
        for name in ("total_steps", "num_envs", "iteration_steps"):
            v = getattr(self, name)
            _require_run(_is_int(v) and v >= 1, name, "an integer >= 1", v)
        _require_run(
            self.iteration_steps % self.num_envs == 0,
            "iteration_steps",
            f"a multiple of num_envs={self.num_envs}",
            self.iteration_steps,
        )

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
    """IPPO hyper-parameters. Defaults are the default recipe (docs/design.md); Table I's values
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
        for name in ("reg_alpha", "ent_coef"):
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


@dataclass(frozen=True)
class TrainConfig:
    """A training run: method, task, network, run length and the method's hyper-parameters."""

    method: Method = field(default_factory=PPOMethod, metadata={"inline": True})
    """The method and its trainer's hyper-parameters: ``ppo`` (lgtc-ippo, ippo, momappo) or
    ``sac`` (vdn-sac, qmix-sac). Stored inline (``algo`` and ``ppo`` or ``sac`` at the top of
    ``config.json``); ``TrainConfig(algo=.., ppo=.., sac=..)`` and ``replace(cfg, ppo=..)``
    build it from those keywords (``method_of``)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The task."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Network architecture; its ``variant`` is the method's (see ``model_config``)."""
    run: RunConfig = field(default_factory=RunConfig)
    """Run length, number of environments and iteration size (every method)."""
    teacher: str | None = None
    """A teacher for the PPO methods: 'expert' labels every state the student visits with the
    centralized expert's choice of consumer (the Eq. QP assignment) and/or its velocity
    (``ppo.imitation_target``), and the student is trained towards them with a weight decaying
    to 0 (``ppo.imitation_coef``, ``ppo.imitation_steps``). The student's observation and
    messages never contain them. None: pure RL (paper)."""
    mixed_sizes: tuple[tuple[int, int], ...] = ()
    """Further team sizes ``(N, M)`` trained in turn with the task's own (PPO methods): each
    size has its own batch of ``run.num_envs`` environments, whose episodes carry on across
    iterations, and iteration ``k`` collects from size ``k mod (1 + len)`` (the task's first).
    The networks are the same for every size (equivariant in agents and consumers); the
    evaluations stay on the task. Empty: the task only (paper)."""
    seed: int = 0
    """Seed of parameters, environments and action sampling."""
    run_dir: str = "runs/lgtc-ippo"
    """Output directory: logs, checkpoints, config."""
    checkpoint_every: int = 10
    """Write a checkpoint every this many iterations (and at the end)."""
    threads: int = 0
    """torch intra-op threads (0: leave torch's default)."""
    tensorboard: bool = True
    """Write TensorBoard event files under run_dir/tb (False leaves 'tensorboard' out of
    ``logger``: the switch of configs written before ``logger`` existed)."""
    logger: str = "tensorboard,csv"
    """Where the training scalars, the config and the evaluation metrics go, comma-separated
    names of ``lgtc.algos.loggers.LOGGERS``: 'tensorboard' (run_dir/tb), 'csv'
    (run_dir/progress.csv and eval.csv), 'wandb' (Weights & Biases; ``WANDB_MODE=offline``
    needs no network) and 'mlflow' (run_dir/mlruns unless ``MLFLOW_TRACKING_URI`` is set);
    the last two need the ``lgtc[wandb]`` / ``lgtc[mlflow]`` extras."""
    keep_checkpoints: int = 5
    """Checkpoints kept on disk: the latest this many, plus ``checkpoints/best`` (the one of
    highest score: the evaluation's demand satisfied when the run is evaluated, otherwise the
    iteration's training demand satisfied); 0 keeps every checkpoint."""
    progress: bool = True
    """Show a progress bar."""
    max_minutes: float | None = None
    """Wall-clock cap: stop after the iteration that crosses it (with a checkpoint); None: none."""

    def __post_init__(self) -> None:
        _require_train(
            isinstance(self.method, (PPOMethod, SACMethod)),
            "method",
            "a PPOMethod or a SACMethod",
            self.method,
        )
        _require_train(isinstance(self.run, RunConfig), "run", "a RunConfig", self.run)
        _require_train(
            _is_int(self.checkpoint_every) and self.checkpoint_every >= 1,
            "checkpoint_every",
            "integers >= 1",
            self.checkpoint_every,
        )
        _require_train(
            _is_int(self.threads) and self.threads >= 0, "threads", "integers >= 0", self.threads
        )
        names = self.logger.split(",") if isinstance(self.logger, str) else [self.logger]
        _require_train(
            all(n in LOGGERS for n in names) and len(set(names)) == len(names),
            "logger",
            f"comma-separated distinct names of {LOGGERS} (e.g. 'tensorboard,csv')",
            self.logger,
        )
        _require_train(
            _is_int(self.keep_checkpoints) and self.keep_checkpoints >= 0,
            "keep_checkpoints",
            "integers >= 0 (0: keep every checkpoint)",
            self.keep_checkpoints,
        )
        _require_train(
            self.max_minutes is None or (_real(self.max_minutes) and self.max_minutes > 0),
            "max_minutes",
            "None or a number > 0",
            self.max_minutes,
        )
        if self.model.dim != self.env.dim or self.model.n_kinds != self.env.n_kinds:
            raise ValueError(
                f"TrainConfig.model (dim={self.model.dim}, n_kinds={self.model.n_kinds}) must match "
                f"env (dim={self.env.dim}, n_kinds={self.env.n_kinds})"
            )
        sizes = self.mixed_sizes
        _require_train(
            isinstance(sizes, tuple)
            and all(
                isinstance(p, tuple) and len(p) == 2 and all(_is_int(v) and v >= 1 for v in p)
                for p in sizes
            )
            and (not sizes or self.spec.trainer == "ppo"),
            "mixed_sizes",
            "a tuple of (n_agents, n_consumers) pairs of integers >= 1, for the ppo methods",
            sizes,
        )
        for n, m in sizes:  # each size must be a valid task
            try:
                replace(self.env, n_agents=n, n_consumers=m)
            except ValueError as e:
                raise ValueError(f"TrainConfig.mixed_sizes: ({n}, {m}) is invalid: {e}") from e
        _require_train(
            self.teacher is None or (self.teacher in TEACHERS and self.spec.trainer == "ppo"),
            "teacher",
            f"None, or one of {TEACHERS} for the ppo methods",
            self.teacher,
        )
        if self.spec.trainer == "ppo":  # BPTT chunks tile each environment's rollout
            _require_train(
                self.run.steps_per_env % self.ppo.chunk_len == 0,
                "ppo.chunk_len",
                f"a divisor of run.iteration_steps / run.num_envs = {self.run.steps_per_env}",
                self.ppo.chunk_len,
            )

    @property
    def algo(self) -> str:
        """The method, a key of ``lgtc.algos.registry.ALGOS``."""
        return self.method.algo

    @property
    def ppo(self) -> PPOConfig:
        """The PPO hyper-parameters (the PPO methods only)."""
        if not isinstance(self.method, PPOMethod):
            raise AttributeError(f"TrainConfig.ppo: {self.algo} is a sac method (no ppo section)")
        return self.method.ppo

    @property
    def sac(self) -> SACConfig:
        """The SAC hyper-parameters (the SAC methods only)."""
        if not isinstance(self.method, SACMethod):
            raise AttributeError(f"TrainConfig.sac: {self.algo} is a ppo method (no sac section)")
        return self.method.sac

    @property
    def spec(self) -> AlgoSpec:
        """The method's row of ``ALGOS``."""
        return ALGOS[self.algo]

    @property
    def loggers(self) -> tuple[str, ...]:
        """The names in ``logger`` (without 'tensorboard' when ``tensorboard`` is False)."""
        return tuple(n for n in self.logger.split(",") if self.tensorboard or n != "tensorboard")

    @property
    def team_envs(self) -> tuple[EnvConfig, ...]:
        """The tasks trained in turn: the task, then every ``mixed_sizes`` size of it."""
        sizes = [replace(self.env, n_agents=n, n_consumers=m) for n, m in self.mixed_sizes]
        return (self.env, *sizes)

    @property
    def model_config(self) -> ModelConfig:
        """The network config with the method's variant and the task's speed limit."""
        return replace(self.model, variant=self.spec.variant, v_max=self.env.v_max)


def _flat_keywords(init):
    """``TrainConfig.__init__`` also taking the flat layout's ``algo``, ``ppo`` and ``sac``
    (``method_of``), so that ``TrainConfig(algo="ippo", ppo=...)`` and
    ``dataclasses.replace(cfg, ppo=...)`` keep working; validation runs as always."""

    @functools.wraps(init)
    def __init__(self, *args: Any, algo=None, ppo=None, sac=None, **kw: Any) -> None:
        if algo is not None or ppo is not None or sac is not None:
            kw["method"] = method_of(kw.get("method"), algo, ppo, sac)
        init(self, *args, **kw)

    return __init__


TrainConfig.__init__ = _flat_keywords(TrainConfig.__init__)  # type: ignore[method-assign]


#: Fields of ``RunConfig`` that configs written before it existed held in ``ppo``.
_OLD_RUN_FIELDS = {
    "total_steps": "total_steps",
    "num_envs": "num_envs",
    "rollout": "iteration_steps",
}


def upgrade_config_dict(d: dict[str, Any]) -> dict[str, Any]:
    """A stored ``TrainConfig`` dict in the current layout (a copy; the input is unchanged).

    Configs written before ``RunConfig`` (issue 11) kept the run length in the PPO section:
    ``ppo.total_steps``, ``ppo.num_envs`` and ``ppo.rollout`` become ``run.total_steps``,
    ``run.num_envs`` and ``run.iteration_steps``. Configs written before
    ``ModelConfig.encoder`` existed used the paper's encoder: ``model.encoder = "paper"``.
    Configs written before the method section (issue 20) held both ``ppo`` and ``sac``: the
    one the method does not read is dropped. Current dicts are returned as they are.
    """
    d = copy.deepcopy(d)
    if "run" not in d and isinstance(d.get("ppo"), dict):
        ppo = d["ppo"]
        d["run"] = {new: ppo.pop(old) for old, new in _OLD_RUN_FIELDS.items() if old in ppo}
    if isinstance(d.get("model"), dict) and "encoder" not in d["model"]:
        d["model"]["encoder"] = "paper"
    if "ppo" in d and "sac" in d and d.get("algo", "lgtc-ippo") in ALGOS:
        unread = "sac" if ALGOS[d.get("algo", "lgtc-ippo")].trainer == "ppo" else "ppo"
        del d[unread]  # the flat layout carried both sections; the method reads one
    return d


def load_train_config(d: dict[str, Any]) -> TrainConfig:
    """The ``TrainConfig`` of a stored dict (``config.json``, a checkpoint's ``meta["config"]``,
    a comparison record), upgraded by ``upgrade_config_dict``."""
    return from_dict(TrainConfig, upgrade_config_dict(d))
