"""The records of ``lgtc experiment compare``: one run trained with its evaluations
(``train_with_evals``), its JSON record (``runs/<algo>_s<seed>.json``), the settings that
must match for a stored record to be reused or resumed, and the reference lines of the
expert and the heuristic (``reference.json``)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from lgtc.algos import TrainConfig, Trainer
from lgtc.algos.config import load_train_config, upgrade_config_dict
from lgtc.checkpoint import CheckpointError, atomic_write_text, resolve_checkpoint
from lgtc.configio import to_dict
from lgtc.eval.policy import NetPolicy
from lgtc.eval.rollout import run_episodes
from lgtc.experiments.compare_args import CompareArgs
from lgtc.threads import set_threads

FORMAT = "lgtc-compare-run-v1"
METRICS = ("return_per_agent", "demand_satisfied", "collisions")
#: Settings that must match for a stored run to be reused (``total_steps`` may grow).
_KEY = ("algo", "seed", "eval_every", "eval_episodes", "eval_seed", "config")
#: ``TrainConfig`` fields that do not change a run's results (not compared on reuse).
_LIFECYCLE = ("logger", "keep_checkpoints", "run_dir")


def evaluate(tr: Trainer, episodes: int, seed: int, batch_size: int) -> dict[str, float]:
    """Mean and std over ``episodes`` fixed-seed episodes of the trainer's deterministic
    policy on its task (on the trainer's device)."""
    pol = NetPolicy.of(tr.policy, tr.cfg)
    r = run_episodes(tr.cfg.env, pol, episodes, seed, batch_size, device=tr.device)
    out = {k: r[k] for m in METRICS for k in (m, f"{m}_std")}
    out["eval_s"] = r["wall_s"]
    return out


def eval_points(total: int, every: int, iteration: int) -> list[int]:
    """Environment steps after which a run of budget ``total`` is evaluated: the end of the
    iteration that reaches each multiple of ``every`` (and ``total``)."""
    pts = {
        -(-min(k * every, total) // iteration) * iteration for k in range(1, -(-total // every) + 1)
    }
    return sorted(pts)


def _latest_meta(run_dir: Path) -> dict | None:
    try:
        return json.loads((resolve_checkpoint(run_dir) / "meta.json").read_text())
    except (CheckpointError, OSError, ValueError):
        return None


def _prune_checkpoints(run_dir: Path) -> None:
    """Keep only the latest checkpoint (a SAC checkpoint holds the whole replay buffer)."""
    try:
        latest = resolve_checkpoint(run_dir)
    except CheckpointError:
        return
    for d in (run_dir / "checkpoints").glob("step_*"):
        if d != latest:
            shutil.rmtree(d, ignore_errors=True)


def _settings(record: dict) -> dict:
    """The settings of a run record that must match for it to be reused."""
    out = {k: record.get(k) for k in _KEY}
    if isinstance(out["config"], dict):
        try:  # every field, with the defaults of fields added since the record was written
            out["config"] = json.loads(json.dumps(to_dict(load_train_config(out["config"]))))
        except (ValueError, TypeError):
            out["config"] = upgrade_config_dict(out["config"])
        out["config"].get("run", {}).pop("total_steps", None)  # the budget may grow
        for k in _LIFECYCLE:
            out["config"].pop(k, None)
    return out


def record_header(cfg: TrainConfig, args: CompareArgs) -> dict:
    """The settings a run record starts with (as read back from its JSON file)."""
    full = {
        "format": FORMAT, "algo": cfg.algo, "seed": cfg.seed, "total_steps": cfg.run.total_steps,
        "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
        "eval_seed": args.eval_seed, "config": to_dict(cfg),
    }  # fmt: skip
    return json.loads(json.dumps(full))  # tuples -> lists


def same_settings(a: dict, b: dict) -> list[str]:
    """The settings (``_KEY``) in which two run records differ."""
    sa, sb = _settings(a), _settings(b)
    return [k for k in _KEY if sa[k] != sb[k]]


def train_with_evals(cfg: TrainConfig, args: CompareArgs, json_path: str | Path) -> dict:
    """Train ``cfg`` (its ``run.total_steps``) with an evaluation before training and at every
    ``eval_points``; write the record to ``json_path`` after each evaluation. A complete
    record with the same settings is returned without training."""
    from lgtc.algos.runner import make_trainer, train

    json_path, run_dir = Path(json_path), Path(cfg.run_dir)
    total = cfg.run.total_steps
    full = record_header(cfg, args)
    evals: list[dict] = []
    if json_path.exists():
        old = json.loads(json_path.read_text())
        diff = same_settings(full, old)
        if diff:
            raise ValueError(
                f"{json_path} was made with other settings ({', '.join(diff)}): "
                "use another --out or delete it"
            )
        evals = old["evals"]
    meta = _latest_meta(run_dir)
    done = int(meta["env_steps"]) if meta else 0
    evals = [e for e in evals if e["env_steps"] <= done]  # redo what the run lost
    record = {**full, "evals": evals, "complete": False}
    points = eval_points(total, args.eval_every, cfg.run.iteration_steps)
    if evals and evals[-1]["env_steps"] >= points[-1]:
        record["complete"] = True
        atomic_write_text(json_path, json.dumps(record, indent=1))
        return record

    def log(tr: Trainer, wall: float, cpu: float) -> None:
        evals.append({"env_steps": tr.env_steps, "wall_s": wall, "cpu_s": cpu,
                      **evaluate(tr, args.eval_episodes, args.eval_seed, args.eval_batch)})  # fmt: skip
        record["complete"] = tr.env_steps >= points[-1]
        atomic_write_text(json_path, json.dumps(record, indent=1))
        e = evals[-1]
        print(
            f"[compare] {cfg.algo} seed {cfg.seed}: {tr.env_steps} steps, return/agent "
            f"{e['return_per_agent']:.3f}, demand satisfied {e['demand_satisfied']:.3f}, "
            f"train {wall:.0f} s",
            flush=True,
        )

    def on_iteration(tr: Trainer, logs: dict[str, float]) -> None:
        if tr.env_steps in points and (not evals or evals[-1]["env_steps"] < tr.env_steps):
            log(tr, logs["wall_s"], logs["cpu_s"])
            if not args.keep_all_checkpoints:
                _prune_checkpoints(run_dir)

    if not evals:  # the initial policy (the same whether or not the run has started)
        log(make_trainer(cfg), 0.0, 0.0)
    if meta is None:  # nothing to resume (a run killed before its first checkpoint restarts)
        train(cfg, on_iteration=on_iteration, overwrite=True)
    else:
        stored = upgrade_config_dict(meta["config"])["run"]["total_steps"]
        if stored > total:
            raise ValueError(
                f"{run_dir} was trained for total_steps={stored} > {total}: use another --out"
            )
        extend = total if total > stored else None
        train(resume=run_dir, on_iteration=on_iteration, extend_to=extend)
    if not args.keep_all_checkpoints:
        _prune_checkpoints(run_dir)
    return record


def run_job(job: tuple[TrainConfig, CompareArgs, Path]) -> dict:
    """One comparison run (``job`` = ``train_with_evals``' arguments) in any process: its
    record."""
    set_threads(max(job[0].threads, 1))
    return train_with_evals(*job)


REFERENCE = "reference.json"
REFERENCE_FORMAT = "lgtc-compare-reference-v1"


def write_reference(args: CompareArgs, out: str | Path) -> dict:
    """The centralized expert and the scripted heuristic on the comparison's evaluation
    episodes (its task, ``eval_episodes``, ``eval_seed``): the reference lines of Fig. 4,
    written to ``out/reference.json`` (kept while these settings are the same)."""
    from lgtc.control.expert import Expert
    from lgtc.control.heuristic import NearestDemandHeuristic

    path = Path(out) / REFERENCE
    key = json.loads(json.dumps({"env": to_dict(args.base.env), "eval_episodes": args.eval_episodes,
                                 "eval_seed": args.eval_seed}))  # fmt: skip
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("format") == REFERENCE_FORMAT and all(old.get(k) == v for k, v in key.items()):
            return old
    rec: dict = {"format": REFERENCE_FORMAT, **key}
    for name, pol in (
        ("expert", Expert(args.base.env)),
        ("heuristic", NearestDemandHeuristic(args.base.env)),
    ):
        r = run_episodes(args.base.env, pol, args.eval_episodes, args.eval_seed, args.eval_batch)
        rec[name] = {k: r[k] for m in METRICS for k in (m, f"{m}_std")}
    atomic_write_text(path, json.dumps(rec, indent=1))
    return rec
