"""Frozen config dataclasses to and from JSON-able dicts (lists come back as tuples)."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A nested dict of a config dataclass (tuples become lists in JSON)."""
    return dataclasses.asdict(cfg)


def _tuplify(v: Any) -> Any:
    return tuple(_tuplify(x) for x in v) if isinstance(v, list) else v


def from_dict(cls: type[T], d: dict[str, Any]) -> T:
    """Rebuild ``cls`` from ``to_dict`` output; unknown keys are an error naming them."""
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected a mapping, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown fields {unknown}")
    kw = {}
    for name, v in d.items():
        tp = hints[name]
        if dataclasses.is_dataclass(tp) and isinstance(v, dict):
            kw[name] = from_dict(tp, v)  # type: ignore[arg-type]
        else:
            kw[name] = _tuplify(v)
    return cls(**kw)
