"""Configuration of training (paper §III.C, §IV, Table I): ``TrainConfig``, the task, the
network, the run and the algorithm section (``lgtc.algos.sections``).

``TrainConfig`` holds one section per concern: ``run`` (length and batching, read by every
trainer) and ``method``, the algorithm section: a PPO method with its ``ppo`` hyper-parameters
or a SAC method with its ``sac`` ones (``cfg.algo``, ``cfg.ppo``, ``cfg.sac`` read it); which
trainer a method uses is its row of ``lgtc.algos.registry.ALGOS``. ``load_train_config`` is
the one place where stored configs are read (and older layouts upgraded).
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field, replace
from typing import Any

from lgtc.algos.loggers import LOGGERS
from lgtc.algos.registry import ALGOS, AlgoSpec
from lgtc.algos.sections import (
    IMITATION_TARGETS,
    PPO_ALGOS,
    SAC_ALGOS,
    TEACHERS,
    Method,
    PPOConfig,
    PPOMethod,
    RunConfig,
    SACConfig,
    SACMethod,
    method_of,
)
from lgtc.configio import from_dict
from lgtc.env.config import EnvConfig
from lgtc.models.config import ModelConfig
from lgtc.validation import is_int as _is_int
from lgtc.validation import is_number as _real
from lgtc.validation import requirer

__all__ = [
    "IMITATION_TARGETS", "MIXED_UPDATES", "PPO_ALGOS", "SAC_ALGOS", "TEACHERS", "Method", "PPOConfig",
    "PPOMethod", "RunConfig", "SACConfig", "SACMethod", "TrainConfig", "load_train_config",
    "method_of", "upgrade_config_dict",
]  # fmt: skip

_require_train = requirer("TrainConfig")

#: How mixed team sizes share the updates (``TrainConfig.mixed_update``).
MIXED_UPDATES = ("turns", "joint")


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
    """Further team sizes ``(N, M)`` trained with the task's own (PPO methods): each size has
    its own batch of environments, whose episodes carry on across iterations; how the sizes
    share the iterations and updates is ``mixed_update``. The networks are the same for every
    size (equivariant in agents and consumers); the evaluations stay on the task. Empty: the
    task only (paper)."""
    mixed_update: str = "joint"
    """How ``mixed_sizes`` are trained: 'joint' (each iteration collects ``run.num_envs``
    environments split as evenly as they go among the sizes, the task's first, and every
    gradient step averages one minibatch of each size, so no update pulls towards one size
    alone); 'turns' (each iteration collects ``run.num_envs`` environments of one size and
    updates on it alone, iteration ``k`` taking size ``k mod (1 + len)``, the task's first;
    it collapsed once the imitation weight was low, docs/experiments/adaptation.md; what
    configs stored with
    mixed sizes before this field existed read as)."""
    late_event_kinds: tuple[str, ...] = ()
    """An event curriculum (PPO methods; docs/design.md, "Events and the adaptation suite"): from
    ``late_events_at`` environment steps
    on, each episode that starts draws its event's kind from this tuple instead of
    ``env.event_kinds`` (the same rules: a kind listed twice is drawn twice as often; the
    episodes under way keep theirs); mixed sizes included. (): the task's events throughout."""
    late_events_at: int = 0
    """With ``late_event_kinds``: the environment steps (``run.total_steps`` counts the same
    steps) from which the late kinds are drawn, counted at the start of each iteration."""
    safety_filter: bool = False
    """PPO methods: every training step sends the sampled commands through the decentralized
    CBF filter (``lgtc.control.cbf``, ``CBFConfig.from_env``) before the environment applies
    them, as a robot runs the policy (docs/design.md, "Training"); the log-probabilities
    and the imitation stay those of the network's own sample, so the filter is part of the
    environment the policy learns in. False: the commands go to the environment unfiltered
    (paper)."""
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
        _require_train(
            self.mixed_update in MIXED_UPDATES
            and (self.mixed_update == "turns" or self.run.num_envs >= 1 + len(sizes)),
            "mixed_update",
            f"one of {MIXED_UPDATES} ('joint': at least one of run.num_envs per size)",
            self.mixed_update,
        )
        for n, m in sizes:  # each size must be a valid task
            try:
                replace(self.env, n_agents=n, n_consumers=m)
            except ValueError as e:
                raise ValueError(f"TrainConfig.mixed_sizes: ({n}, {m}) is invalid: {e}") from e
        _require_train(
            isinstance(self.safety_filter, bool)
            and (not self.safety_filter or self.spec.trainer == "ppo"),
            "safety_filter",
            "True or False (True for the ppo methods only)",
            self.safety_filter,
        )
        _require_train(
            self.teacher is None or (self.teacher in TEACHERS and self.spec.trainer == "ppo"),
            "teacher",
            f"None, or one of {TEACHERS} for the ppo methods",
            self.teacher,
        )
        self._check_curriculum()
        if self.spec.trainer == "ppo":  # BPTT chunks tile each environment's rollout
            _require_train(
                self.run.steps_per_env % self.ppo.chunk_len == 0,
                "ppo.chunk_len",
                f"a divisor of run.iteration_steps / run.num_envs = {self.run.steps_per_env}",
                self.ppo.chunk_len,
            )

    def _check_curriculum(self) -> None:
        late = self.late_event_kinds
        _require_train(
            isinstance(late, tuple)
            and (not late or (self.env.event_kinds and self.spec.trainer == "ppo")),
            "late_event_kinds",
            "a tuple of event kinds (lgtc.env.events.EVENT_KINDS), non-empty only for the ppo "
            "methods on a task with events (env.event_kinds)",
            late,
        )
        _require_train(
            _is_int(self.late_events_at) and self.late_events_at >= 0,
            "late_events_at",
            "integers >= 0 (environment steps)",
            self.late_events_at,
        )
        for env in self.team_envs if late else ():  # the late kinds must suit every size
            try:
                replace(env, event_kinds=late)
            except ValueError as e:
                raise ValueError(f"TrainConfig.late_event_kinds: {late} is invalid: {e}") from e

    def event_kinds_at(self, env_steps: int) -> tuple[str, ...]:
        """The kinds that the episodes starting in an iteration that begins after
        ``env_steps`` environment steps draw from (``late_event_kinds``)."""
        if self.late_event_kinds and env_steps >= self.late_events_at:
            return self.late_event_kinds
        return self.env.event_kinds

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
    def team_num_envs(self) -> tuple[int, ...]:
        """Environments of each team (``team_envs``): ``run.num_envs`` each, or split as
        evenly as they go (the first teams one more) when ``mixed_update = 'joint'``."""
        n, B = len(self.team_envs), self.run.num_envs
        if self.mixed_update == "joint":
            return tuple(B // n + (k < B % n) for k in range(n))
        return (B,) * n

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

    Configs written before ``RunConfig`` kept the run length in the PPO section:
    ``ppo.total_steps``, ``ppo.num_envs`` and ``ppo.rollout`` become ``run.total_steps``,
    ``run.num_envs`` and ``run.iteration_steps``. Configs written before
    ``ModelConfig.encoder`` existed used the paper's encoder: ``model.encoder = "paper"``.
    Configs written before the method section (docs/semantics.md §6) held both ``ppo`` and
    ``sac``: the
    one the method does not read is dropped. Configs written before
    ``TrainConfig.mixed_update`` trained mixed sizes in turns: ``mixed_update = "turns"`` where
    they have ``mixed_sizes`` (without them the field changes nothing and takes its default).
    Current dicts are returned as they are.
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
    if "mixed_update" not in d and d.get("mixed_sizes"):  # without them it changes nothing
        d["mixed_update"] = "turns"
    return d


def load_train_config(d: dict[str, Any]) -> TrainConfig:
    """The ``TrainConfig`` of a stored dict (``config.json``, a checkpoint's ``meta["config"]``,
    a comparison record), upgraded by ``upgrade_config_dict``."""
    return from_dict(TrainConfig, upgrade_config_dict(d))
