"""Where a run's figures go (``TrainConfig.logger``): TensorBoard, CSV, Weights & Biases, MLflow.

Every logger receives the run's config once, each iteration's training row (``log_train``)
and each evaluation's metrics (``log_eval``), indexed by environment steps, the x-axis of
every figure. A resumed run continues its history: TensorBoard purges what was logged after
the checkpoint being resumed (``purge_step`` is that checkpoint's env steps + 1), the CSV
files drop those rows, and W&B / MLflow continue the same run (its id is kept in the run
directory), their charts keyed by ``env_steps``.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any, Protocol

from lgtc.checkpoint import atomic_write_text
from lgtc.validation import require_extra

LOGGERS = ("tensorboard", "csv", "wandb", "mlflow")
#: The extra that installs each optional logger.
EXTRAS = {"wandb": "wandb", "mlflow": "mlflow"}


class RunLogger(Protocol):
    def log_train(self, row: dict[str, float], step: int) -> None: ...

    def log_eval(self, metrics: dict[str, float], step: int) -> None: ...

    def close(self) -> None: ...


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _rewrite_csv(path: Path, keep_up_to: int, fieldnames: tuple[str, ...] | None) -> None:
    """Drop the rows of ``path`` logged after iteration ``keep_up_to`` (they will be redone);
    a log written before ``RunConfig`` numbers its rows by ``update``."""
    if not path.exists():
        return
    reader = csv.DictReader(path.open())
    rows, fields = list(reader), fieldnames or tuple(reader.fieldnames or ())
    keep = []
    for r in rows:
        if "iteration" not in r:
            r["iteration"] = r.pop("update", "0")
        if float(r["iteration"]) <= keep_up_to:
            keep.append(r)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    w.writerows(keep)
    atomic_write_text(path, buf.getvalue())


class CsvLogger:
    """``progress.csv``: one row per iteration (``fields``); ``eval.csv``: one row per
    evaluation (``iteration``, ``env_steps`` and the metrics)."""

    def __init__(self, run: Path, fields: tuple[str, ...], resume_iteration: int | None) -> None:
        self.progress, self.evals, self.fields = run / "progress.csv", run / "eval.csv", fields
        if resume_iteration is None:
            atomic_write_text(self.progress, ",".join(fields) + "\n")
        else:
            _rewrite_csv(self.progress, resume_iteration, fields)
            _rewrite_csv(self.evals, resume_iteration, None)
        self.iteration = 0.0

    def log_train(self, row: dict[str, float], step: int) -> None:
        self.iteration = row.get("iteration", self.iteration)
        with self.progress.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore").writerow(row)

    def log_eval(self, metrics: dict[str, float], step: int) -> None:
        row = {"iteration": self.iteration, "env_steps": step, **metrics}
        new = not self.evals.exists()
        with self.evals.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=tuple(row), extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)

    def close(self) -> None:
        pass


class TensorBoardLogger:
    """``run/tb``: scalars ``train/<field>`` and ``eval/<metric>`` at env steps; the config as
    text at the start of a new run."""

    def __init__(self, run: Path, config: dict, resume_steps: int | None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        purge = None if resume_steps is None else resume_steps + 1
        self.w = SummaryWriter(str(run / "tb"), purge_step=purge)
        if resume_steps is None:
            self.w.add_text("config", "```\n" + json.dumps(config, indent=1) + "\n```", 0)

    def log_train(self, row: dict[str, float], step: int) -> None:
        for k, v in row.items():
            self.w.add_scalar(f"train/{k}", v, step)

    def log_eval(self, metrics: dict[str, float], step: int) -> None:
        for k, v in metrics.items():
            self.w.add_scalar(f"eval/{k}", v, step)

    def close(self) -> None:
        self.w.close()


def _run_id(path: Path, make) -> tuple[str, bool]:
    """The id stored at ``path`` (a resumed run), or a new one from ``make()`` (stored)."""
    if path.is_file():
        return path.read_text().strip(), True
    rid = make()
    atomic_write_text(path, rid + "\n")
    return rid, False


class WandbLogger:
    """A W&B run (project ``WANDB_PROJECT`` or 'lgtc', named after the run directory, files
    under it); ``WANDB_MODE=offline`` writes it locally for a later ``wandb sync``."""

    def __init__(self, run: Path, config: dict, resume_steps: int | None) -> None:
        import secrets

        import wandb

        rid, _ = _run_id(run / "wandb_id", lambda: secrets.token_hex(8))
        self.run = wandb.init(
            project=os.environ.get("WANDB_PROJECT", "lgtc"), name=run.name, id=rid,
            resume="allow", dir=str(run), config=config,
        )  # fmt: skip
        self.run.define_metric("env_steps")
        for prefix in ("train/*", "eval/*"):
            self.run.define_metric(prefix, step_metric="env_steps")

    def log_train(self, row: dict[str, float], step: int) -> None:
        self.run.log({"env_steps": step, **{f"train/{k}": v for k, v in row.items()}})

    def log_eval(self, metrics: dict[str, float], step: int) -> None:
        self.run.log({"env_steps": step, **{f"eval/{k}": v for k, v in metrics.items()}})

    def close(self) -> None:
        self.run.finish()


class MlflowLogger:
    """An MLflow run in experiment 'lgtc': the config as params and as ``config.json``, metrics
    at env steps. The store is ``MLFLOW_TRACKING_URI`` (a server or a database) when set,
    otherwise a file store in ``run/mlruns`` (``mlflow ui --backend-store-uri run/mlruns``),
    which needs no server (MLflow keeps it in maintenance mode: ``MLFLOW_ALLOW_FILE_STORE``
    is set for it)."""

    def __init__(self, run: Path, config: dict, resume_steps: int | None) -> None:
        import mlflow

        uri = os.environ.get("MLFLOW_TRACKING_URI")
        if not uri:
            uri = (run / "mlruns").resolve().as_uri()
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        self.client = c = mlflow.MlflowClient(tracking_uri=uri)
        exp = c.get_experiment_by_name("lgtc")
        exp_id = exp.experiment_id if exp else c.create_experiment("lgtc")
        self.id, resumed = _run_id(
            run / "mlflow_run_id", lambda: c.create_run(exp_id, run_name=run.name).info.run_id
        )
        if resumed:
            c.update_run(self.id, status="RUNNING")
        else:
            from mlflow.entities import Param

            params = [Param(k, str(v)[:500]) for k, v in _flat(config).items()]
            for i in range(0, len(params), 100):
                c.log_batch(self.id, params=params[i : i + 100])
            c.log_dict(self.id, config, "config.json")

    def _log(self, prefix: str, values: dict[str, float], step: int) -> None:
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        ms = [Metric(f"{prefix}/{k}", float(v), now, step) for k, v in values.items()]
        self.client.log_batch(self.id, metrics=ms)

    def log_train(self, row: dict[str, float], step: int) -> None:
        self._log("train", row, step)

    def log_eval(self, metrics: dict[str, float], step: int) -> None:
        self._log("eval", metrics, step)

    def close(self) -> None:
        self.client.set_terminated(self.id)


def open_loggers(
    names: tuple[str, ...],
    run: Path,
    config: dict,
    fields: tuple[str, ...],
    resume: tuple[int, int] | None,
) -> list[RunLogger]:
    """The loggers ``names`` for ``run``; ``resume`` is ``(iteration, env_steps)`` of the
    checkpoint a resumed run continues from (None for a new run)."""
    for n in names:
        if n in EXTRAS:
            require_extra(n, EXTRAS[n], f"TrainConfig.logger {n!r}")
    it, steps = resume if resume is not None else (None, None)
    make = {
        "csv": lambda: CsvLogger(run, fields, it),
        "tensorboard": lambda: TensorBoardLogger(run, config, steps),
        "wandb": lambda: WandbLogger(run, config, steps),
        "mlflow": lambda: MlflowLogger(run, config, steps),
    }
    return [make[n]() for n in names]
