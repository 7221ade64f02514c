"""``lgtc experiment compare``: learning curves of every method over seeds (paper Fig. 4).

Each (algorithm, seed) run trains on one task and, before training and every ``eval_every``
environment steps, evaluates its deterministic policy on the same fixed-seed episodes
(``lgtc.eval.rollout.run_episodes``), through the runner's ``on_iteration`` hook: the run is
the ordinary ``train`` run, observed between iterations. Layout of ``out``::

    runs/<algo>_s<seed>.json   per-evaluation metrics of one run (rewritten atomically)
    train/<algo>_s<seed>/      the run directory (checkpoints, progress.csv)
    reference.json             the expert and the heuristic on the same evaluation episodes
    compare.png                Fig. 4: mean (line) and ± one std over seeds (shading) of the
                               return, demand satisfied and collisions, with the expert and
                               the heuristic as reference lines
    compare.md                 final mean ± std per method

A killed comparison resumes: complete runs are skipped, an incomplete one continues from its
latest checkpoint (``train --resume``), keeping the evaluations made up to it (the later ones
are made again, identically: a resumed run is bit-identical to an uninterrupted one). A
larger ``--run.total-steps`` extends finished runs (``train --resume --extend-to``).
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import tyro

from lgtc.algos import ALGOS, SACConfig, TrainConfig
from lgtc.algos.config import PPOMethod, SACMethod
from lgtc.checkpoint import atomic_write_text
from lgtc.experiments.compare_plots import compare_table, curves, load_runs, plot_compare
from lgtc.experiments.compare_runs import (
    FORMAT,
    METRICS,
    eval_points,
    evaluate,
    record_header,
    run_job,
    same_settings,
    train_with_evals,
    write_reference,
)
from lgtc.experiments.jobs import run_jobs
from lgtc.threads import set_threads
from lgtc.validation import is_int, requirer

__all__ = [
    "FORMAT", "METRICS", "CompareArgs", "compare_command", "compare_command_for",
    "compare_table", "curves", "eval_points", "evaluate", "load_runs", "plot_compare",
    "record_header", "run_compare", "same_settings", "train_with_evals",
]  # fmt: skip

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


def run_compare(args: CompareArgs, out: str | Path) -> dict[str, list[dict]]:
    """Train every method for every seed (resuming what ``out`` holds), evaluating as they
    train; redraw the figure and the table after each run. Returns ``load_runs(out)``."""
    root = Path(out)
    set_threads(args.threads)
    t0 = time.perf_counter()
    write_reference(args, root)
    jobs = []
    for algo in args.algos:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            name = f"{algo}_s{seed}"
            cfg = args.train_config(algo, seed, root / "train" / name)
            jobs.append((cfg, args, root / "runs" / f"{name}.json"))
    backend = "ray" if args.ray is not None else "serial" if args.workers == 1 else "process"
    if backend != "serial":
        jobs.sort(key=lambda j: -j[0].spec.cost)  # longest first (stable)

    def done(job: tuple, record: dict) -> None:
        cfg, _, path = job
        if backend == "ray":
            atomic_write_text(path, json.dumps(record, indent=1))  # a node's record, here
        if backend != "serial":
            print(f"[compare] finished {cfg.algo} seed {cfg.seed} ({backend}, "
                  f"{(time.perf_counter() - t0) / 60:.1f} min)", flush=True)  # fmt: skip
        plot_compare(root)
        compare_table(root)

    run_jobs(run_job, jobs, backend, args.workers, args.ray, args.threads, on_done=done)
    print(f"[compare] all runs done in {(time.perf_counter() - t0) / 60:.1f} min")
    return load_runs(root)


def compare_command_for(default: CompareArgs, on_parse: Callable[[dict], None] | None = None):
    """The ``experiment compare`` command with ``default`` as the arguments every flag
    overrides (``lgtc experiment compare --preset NAME`` starts from a preset's sections);
    with ``on_parse``, the command only hands it ``{"args": .., "out": ..}``."""

    def compare_command(
        args: Annotated[CompareArgs, tyro.conf.arg(name="")] = default,
        out: str = "docs/results/compare",
        plot_only: bool = False,
    ) -> dict[str, list[dict]] | None:
        """Paper Fig. 4: train every method for every seed on one task, evaluate periodically,
        and draw the learning curves (every field of the arguments is a flag: ``--seeds``,
        ``--run.total-steps``, ``--ppo.lr``, ``--sac.lr``...; ``--preset NAME``, first, makes a
        named recipe the base config of every run; without it the base is ``TrainConfig()``,
        pure RL on the static task). Rerunning resumes. ``--ray
        [ADDRESS]`` runs each (method, seed) as a Ray task.

        Args:
            args: what to train and how to evaluate.
            out: output folder (see the module docstring).
            plot_only: only redraw the figure and the table from ``out/runs/*.json``.
        """
        if on_parse is not None:
            on_parse({"args": args, "out": out})
            return None
        if not plot_only:
            run_compare(args, out)
        fig = plot_compare(out)
        table = compare_table(out)
        print(table + f"[compare] wrote {fig} and {Path(out) / 'compare.md'}")
        return load_runs(out)

    return compare_command


compare_command = compare_command_for(CompareArgs())
