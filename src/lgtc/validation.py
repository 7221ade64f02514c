"""Input validation shared by every config: errors name the field and the accepted values."""

from __future__ import annotations

import math
from collections.abc import Callable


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
