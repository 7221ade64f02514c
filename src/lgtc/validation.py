"""Input validation shared by every config: errors name the field and the accepted values."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch


def require(cond: bool, name: str, accepted: str, value: object) -> None:
    """Raise ``ValueError`` naming the field ``name`` and its accepted values unless ``cond``."""
    if not cond:
        raise ValueError(f"{name}={value!r} is invalid: accepted values are {accepted}")


def requirer(owner: str) -> Callable[[bool, str, str, object], None]:
    """``require`` with field names prefixed by ``owner`` (e.g. ``ModelConfig.unfolds``)."""

    def check(cond: bool, name: str, accepted: str, value: object) -> None:
        require(cond, f"{owner}.{name}", accepted, value)

    return check


def is_int(v: object) -> bool:
    """An integer (bool excluded)."""
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: object) -> bool:
    """A finite real number (bool excluded)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class MissingExtraError(ValueError):
    """An optional path was asked for without the extra that installs it."""


def require_extra(module: str, extra: str, what: str) -> None:
    """Import ``module``, or raise ``MissingExtraError``: ``what`` needs it, installed by the
    ``lgtc[extra]`` extra."""
    import importlib

    try:
        importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(
            f"{what} needs {module}, which is not installed: pip install 'lgtc[{extra}]'"
        ) from None


DEVICES = ("cpu", "cuda", "auto")
#: How errors name the accepted device values.
DEVICE_VALUES = "'cpu', 'cuda', 'cuda:k' (k an integer >= 0) or 'auto'"


def is_device_name(device: object) -> bool:
    """``'cpu'``, ``'cuda'``, ``'cuda:k'`` (``k`` an integer >= 0) or ``'auto'``; whether this
    machine has that device is ``resolve_device``'s check."""
    if not isinstance(device, str):
        return False
    return device in DEVICES or (device.startswith("cuda:") and device[5:].isdigit())


def resolve_device(device: str | torch.device) -> torch.device:
    """``'cpu'``, ``'cuda'`` (or ``'cuda:k'``), ``'auto'`` (cuda when available, else cpu) or a
    ``torch.device`` -> ``torch.device``. Raises ``ValueError`` naming the accepted values, or
    saying that CUDA is not available."""
    import torch

    if isinstance(device, torch.device):
        name = device.type
    elif is_device_name(device):
        name = device
    else:
        raise ValueError(f"device={device!r} is invalid: accepted values are {DEVICE_VALUES}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device!r}: CUDA is not available on this machine (use 'auto')")
    dev = torch.device(device)
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(
            f"device={device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)"
        )
    return dev
