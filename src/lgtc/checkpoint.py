"""Checkpoints that load without executing code: safetensors for tensors, JSON for the rest.

A checkpoint is a directory ``<run>/checkpoints/step_<k>/`` holding ``tensors.safetensors``
(weights, optimizer moments, RNG states, environment state) and ``meta.json`` (config,
counters, optimizer hyper-parameters). It is written into a temporary sibling directory and
renamed into place, and ``<run>/checkpoints/latest`` (a one-line text file) is replaced
atomically afterwards, so a run killed at any moment leaves the previous checkpoint intact.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

TENSORS = "tensors.safetensors"
META = "meta.json"
FORMAT = "lgtc-checkpoint-v1"
#: The recommended policy (preset ``default``; docs/results.md), relative to the repository
#: root: what ``lgtc eval``, ``lgtc experiment adapt``, ``lgtc export`` and ``lgtc deploy sim``
#: load when no checkpoint is given.
RECOMMENDED = "docs/results/checkpoints/default"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated, corrupt, of an unknown format, or disagrees with its
    config."""


class CheckpointWriteError(CheckpointError):
    """A checkpoint could not be written (a full disk, a read-only file system...); the
    previous checkpoint is intact."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish(tmp: str | Path, path: str | Path, directory: bool = False) -> None:
    """Rename a finished temporary file (or directory) onto ``path`` atomically, with the
    permissions a plain ``open`` would have given it (``mkstemp`` creates them 0600)."""
    os.chmod(tmp, (0o777 if directory else 0o666) & ~_umask())
    os.replace(tmp, path)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temp file in the same directory, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        publish(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_checkpoint(
    run_dir: str | Path, step: int, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> Path:
    """Save a checkpoint for ``step`` under ``run_dir/checkpoints`` and point ``latest`` at it.

    A failed write (``OSError``, or safetensors' error for one, e.g. ``File too large``) raises
    ``CheckpointWriteError`` naming the path and the error; the temporary directory is removed
    and ``latest`` still names the previous checkpoint."""
    root = Path(run_dir) / "checkpoints"
    final = root / f"step_{step:010d}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{final.name}.", suffix=".tmp"))
    except OSError as e:
        raise _write_error(root, final, e) from e
    try:
        save_file(
            {k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp / TENSORS)
        )
        (tmp / META).write_text(json.dumps({"format": FORMAT, "step": step, **meta}, indent=1))
        if final.exists():
            shutil.rmtree(final)
        publish(tmp, final, directory=True)
    except (OSError, SafetensorError) as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise _write_error(root, final, e) from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:
        atomic_write_text(root / "latest", final.name + "\n")
    except OSError as e:
        raise _write_error(root, final, e) from e
    return final


def _write_error(root: Path, final: Path, e: BaseException) -> CheckpointWriteError:
    """The one-line report of a failed write of checkpoint ``final``."""
    why = f"{e.strerror} (errno {e.errno})" if isinstance(e, OSError) and e.strerror else str(e)
    latest = root / "latest"
    try:
        prev = latest.read_text().strip() if latest.is_file() else None
    except OSError:
        prev = None
    kept = (
        f"the previous checkpoint {root / prev} is intact"
        if prev
        else "no earlier checkpoint of this run exists"
    )
    return CheckpointWriteError(f"could not write checkpoint {final}: {why}; {kept}")


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory from a run directory (its latest), a ``checkpoints`` dir, a
    pointer file in it (``checkpoints/latest`` or ``checkpoints/best``) or itself."""
    p = Path(path)
    if p.is_file() and p.name in ("latest", "best"):
        ck = p.parent / p.read_text().strip()
        if not (ck / META).is_file():
            raise CheckpointError(f"{p} points at {ck.name}, which no longer exists")
        return ck
    for root in (p / "checkpoints", p):
        latest = root / "latest"
        if latest.is_file():
            return root / latest.read_text().strip()
    if (p / META).is_file():
        return p
    hint = (
        " (run from the repository root, or name a checkpoint)" if str(path) == RECOMMENDED else ""
    )
    raise CheckpointError(
        f"no checkpoint found at {p} (expected a run directory or a checkpoint directory){hint}"
    )


def load_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Load ``(tensors, meta)``; never unpickles. Raises ``CheckpointError`` with the reason."""
    ck = resolve_checkpoint(path)
    try:
        meta = json.loads((ck / META).read_text())
    except FileNotFoundError as e:
        raise CheckpointError(f"checkpoint {ck} has no {META}") from e
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {ck}: {META} is corrupt or truncated ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(
            f"checkpoint {ck}: unknown format {meta.get('format') if isinstance(meta, dict) else meta!r}, expected {FORMAT}"
        )
    try:
        tensors = load_file(str(ck / TENSORS))
    except FileNotFoundError as e:
        raise CheckpointError(f"checkpoint {ck} has no {TENSORS}") from e
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint {ck}: {TENSORS} is corrupt or truncated ({e})") from e
    return tensors, meta


def prefixed(prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v for k, v in tensors.items()}


def unprefixed(prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    p = prefix + "."
    return {k[len(p) :]: v for k, v in tensors.items() if k.startswith(p)}


def optimizer_to_flat(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split an optimizer state dict into tensors (safetensors) and JSON-able rest."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for idx, st in sd["state"].items():
        for key, val in st.items():
            if isinstance(val, torch.Tensor):
                tensors[f"{idx}.{key}"] = val.clone()
            else:
                scalars.setdefault(str(idx), {})[key] = val
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def optimizer_from_flat(
    opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, val in tensors.items():
        idx, key = name.split(".", 1)
        state.setdefault(int(idx), {})[key] = val
    for idx, st in meta.get("scalars", {}).items():
        state.setdefault(int(idx), {}).update(st)
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
