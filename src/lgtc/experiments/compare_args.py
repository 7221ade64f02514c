"""``CompareArgs``: what ``lgtc experiment compare`` trains and how it evaluates (its runs:
``lgtc.experiments.compare_runs``; the command: ``lgtc.experiments.compare``)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import tyro

from lgtc.algos import ALGOS, SACConfig, TrainConfig
from lgtc.algos.config import PPOMethod, SACMethod
from lgtc.validation import is_int, requirer

_require = requirer("CompareArgs")


def compare_base(cfg: TrainConfig | None = None) -> TrainConfig:
    """``cfg`` (default ``TrainConfig()``) as the comparison's base: one torch thread per run,
    no TensorBoard, no progress bar (the settings of every comparison recorded so far)."""
    return replace(cfg or TrainConfig(), threads=1, tensorboard=False, progress=False)


@dataclass(frozen=True)
class CompareArgs:
    """What ``lgtc experiment compare`` trains and how it evaluates."""

    algos: tuple[str, ...] = tuple(ALGOS)
    """Methods to compare (keys of ``lgtc.algos.ALGOS``)."""
    seeds: int = 4
    """Runs per method (seeds ``first_seed .. first_seed + seeds - 1``)."""
    first_seed: int = 0
    """Seed of the first run of each method."""
    eval_every: int = 49_152
    """Environment steps between evaluations (rounded up to whole iterations)."""
    eval_episodes: int = 50
    """Evaluation episodes (deterministic policy, the same seeded episodes for every method
    and evaluation)."""
    eval_seed: int = 100_000
    """Seed of the evaluation episodes."""
    eval_batch: int = 25
    """Environments stepped together during evaluation."""
    base: Annotated[TrainConfig, tyro.conf.arg(name=""), tyro.conf.AvoidSubcommands] = field(
        default_factory=compare_base
    )
    """Every run's config: the task (``--env.*``), the network (``--model.*``), the run
    (``--run.*``), the PPO methods' section (``--ppo.*``), ``--threads`` (1) and the rest of
    ``lgtc train``'s flags. The comparison sets each run's method (``--algos``), seed
    (``--first-seed``) and directory (``--out``): ``--algo``, ``--seed`` and ``--run-dir``
    are refused; a SAC run leaves out the PPO methods' ``teacher`` and ``mixed_sizes``."""
    sac: SACConfig = field(default_factory=SACConfig)
    """Hyper-parameters of the SAC methods."""
    workers: int = 1
    """Runs trained at once, each in its own process (``--threads`` threads each); with more
    than one, the costliest runs (SAC) start first. A run's result does not depend on it."""
    keep_all_checkpoints: bool = False
    """Keep every checkpoint of the runs (default: only the latest)."""
    ray: str | None = None
    """Run each (method, seed) as a Ray task instead of ``workers`` processes (the
    ``lgtc[ray]`` extra): 'local' (``--ray`` alone) starts a Ray on this machine with
    ``workers`` CPUs, bound to 127.0.0.1; an address (``HOST:6379``, 'auto') joins a cluster
    started with ``ray start --head`` (``out`` must then be on a file system every node
    sees). The runs and their results are the same as with ``--workers``."""

    def __post_init__(self) -> None:
        bad = [a for a in self.algos if a not in ALGOS]
        _require(not bad, "algos", f"methods of {tuple(ALGOS)}", self.algos)
        for name in ("seeds", "eval_every", "eval_episodes", "eval_batch", "workers"):
            v = getattr(self, name)
            _require(is_int(v) and v >= 1, name, "integers >= 1", v)
        b, d = self.base, TrainConfig()
        _require(isinstance(b, TrainConfig) and isinstance(b.method, PPOMethod), "base",
                 "a TrainConfig of a ppo method (its section is the PPO methods')", b)  # fmt: skip
        _require(b.threads >= 1, "base.threads", "integers >= 1", b.threads)
        for name, instead in (("algo", "--algos"), ("seed", "--first-seed"), ("run_dir", "--out")):
            _require(getattr(b, name) == getattr(d, name), f"base.{name}",
                     f"{getattr(d, name)!r} (set per run: use {instead})", getattr(b, name))  # fmt: skip

    @classmethod
    def from_preset(cls, preset: TrainConfig) -> CompareArgs:
        """The default arguments with ``preset`` as the base (``experiment compare --preset
        NAME``)."""
        return cls(base=compare_base(preset))

    @property
    def env(self):
        """The task (``base.env``)."""
        return self.base.env

    @property
    def run(self):
        """Every run's length, environments and iteration size (``base.run``)."""
        return self.base.run

    @property
    def threads(self) -> int:
        """torch threads per run (``base.threads``)."""
        return self.base.threads

    def train_config(self, algo: str, seed: int, run_dir: str | Path) -> TrainConfig:
        """The ``TrainConfig`` of one run: the base with the method's section, the seed and
        the run directory."""
        if ALGOS[algo].trainer == "ppo":
            return replace(self.base, method=PPOMethod(algo, self.base.ppo), seed=seed,
                           run_dir=str(run_dir))  # fmt: skip
        return replace(self.base, method=SACMethod(algo, self.sac), seed=seed,
                       run_dir=str(run_dir), teacher=None, mixed_sizes=())  # fmt: skip


def _base_keywords(init):
    """``CompareArgs.__init__`` also taking the keywords of the layout before ``base``
    (``env``, ``model``, ``run``, ``ppo``, ``threads``, ``keep_checkpoints``), set on the base,
    so that ``replace(args, run=...)`` keeps working."""
    names = ("env", "model", "run", "ppo", "threads")

    @functools.wraps(init)
    def __init__(self, *args: Any, **kw: Any) -> None:
        moved = {k: kw.pop(k) for k in names if k in kw}
        if moved:
            kw["base"] = replace(kw.get("base", compare_base()), **moved)
        if "keep_checkpoints" in kw:
            kw["keep_all_checkpoints"] = kw.pop("keep_checkpoints")
        init(self, *args, **kw)

    return __init__


CompareArgs.__init__ = _base_keywords(CompareArgs.__init__)  # type: ignore[method-assign]
