"""Frozen config dataclasses to and from JSON-able dicts (lists come back as tuples).

A field with ``metadata={"inline": True}`` (a tagged union such as ``TrainConfig.method``) is
stored inline: its keys sit in the parent's dict, and ``from_dict`` rebuilds the first member
of the union whose fields hold those keys and that validates. ``override`` applies dotted
settings (``{"ppo.lr": 1e-3}``) with ``dataclasses.replace``, so validation runs again.
"""

from __future__ import annotations

import copy
import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def _inline(f: dataclasses.Field) -> bool:
    return bool(f.metadata.get("inline"))


def to_dict(cfg: Any) -> dict[str, Any]:
    """A nested dict of a config dataclass (tuples become lists in JSON)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        d = _plain(v)
        if _inline(f):
            out.update(d)
        else:
            out[f.name] = d
    return out


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_dict(v)
    if isinstance(v, (list, tuple)):
        return type(v)(_plain(x) for x in v)
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return copy.deepcopy(v)


def _tuplify(v: Any) -> Any:
    return tuple(_tuplify(x) for x in v) if isinstance(v, list) else v


def _members(tp: Any) -> tuple[type, ...]:
    return typing.get_args(tp) if typing.get_origin(tp) is typing.Union else (tp,)


def _from_inline(owner: str, tp: Any, d: dict[str, Any]) -> Any:
    """The member of the union ``tp`` that the inline keys ``d`` build."""
    errors = []
    for member in _members(tp):
        if set(d) <= {f.name for f in dataclasses.fields(member)}:
            try:
                return from_dict(member, d)
            except ValueError as e:
                errors.append(str(e))
    names = [m.__name__ for m in _members(tp)]
    raise ValueError(
        f"{owner}: the fields {sorted(d)} make none of {names}"
        + (f" ({errors[0]})" if errors else "")
    )


def from_dict(cls: type[T], d: dict[str, Any]) -> T:
    """Rebuild ``cls`` from ``to_dict`` output; unknown keys are an error naming them."""
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected a mapping, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    names = {f.name for f in fields}
    inline = [f for f in fields if _inline(f)]
    member_keys = {f.name: set() for f in inline}
    for f in inline:
        for m in _members(hints[f.name]):
            member_keys[f.name] |= {g.name for g in dataclasses.fields(m)}
    known = names | set().union(*member_keys.values())
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown fields {unknown}")
    kw = {}
    for f in inline:
        sub = {k: v for k, v in d.items() if k in member_keys[f.name] and k not in names}
        if sub:
            kw[f.name] = _from_inline(cls.__name__, hints[f.name], sub)
    for name, v in d.items():
        if name not in names:
            continue
        tp = hints[name]
        if dataclasses.is_dataclass(tp) and isinstance(v, dict):
            kw[name] = from_dict(tp, v)  # type: ignore[arg-type]
        else:
            kw[name] = _tuplify(v)
    return cls(**kw)


def parse_value(tp: Any, text: str) -> Any:
    """``text`` as a value of the field type ``tp`` (int, float, bool, str, None, tuples)."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        if text in ("None", "none") and type(None) in args:
            return None
        for a in (a for a in args if a is not type(None)):
            try:
                return parse_value(a, text)
            except ValueError:
                continue
        raise ValueError(f"{text!r} is not a {tp}")
    if typing.get_origin(tp) is tuple:
        item = args[0] if args else str
        return tuple(parse_value(item, t) for t in text.replace(",", " ").split())
    if typing.get_origin(tp) is typing.Literal:
        if text not in args:
            raise ValueError(f"{text!r} is invalid: accepted values are {args}")
        return text
    if tp is bool:
        if text.lower() not in ("true", "false"):
            raise ValueError(f"{text!r} is invalid: accepted values are True or False")
        return text.lower() == "true"
    return tp(text) if tp in (int, float, str) else text


def override(cfg: T, path: str, value: Any, _full: str | None = None) -> T:
    """``cfg`` with the field at the dotted ``path`` (``"ppo.lr"``, ``"model.feat_dim"``; dashes
    read as underscores) set to ``value`` (a string is parsed as the field's type), rebuilt
    with ``dataclasses.replace`` at every level, so every ``__post_init__`` validates it."""
    full = _full or path
    head, _, rest = path.replace("-", "_").partition(".")
    try:
        cur = getattr(cfg, head)
    except AttributeError as e:
        raise ValueError(f"{full}: {e}") from None
    if rest:
        return dataclasses.replace(cfg, **{head: override(cur, rest, value, full)})  # type: ignore[type-var]
    names = {f.name for f in dataclasses.fields(cfg)}  # type: ignore[arg-type]
    if head not in names and not isinstance(value, str):
        return dataclasses.replace(cfg, **{head: value})  # type: ignore[type-var]
    if isinstance(value, str):
        owner = next(
            (type(o) for o in _owners(cfg) if head in {f.name for f in dataclasses.fields(o)}),
            None,
        )
        if owner is None:
            raise ValueError(f"{full}: {type(cfg).__name__} has no field {head!r}")
        value = parse_value(typing.get_type_hints(owner)[head], value)
    return dataclasses.replace(cfg, **{head: value})  # type: ignore[type-var]


def _owners(cfg: Any) -> list[Any]:
    """``cfg`` and the members of its inline fields (whose fields read as its own)."""
    return [cfg] + [getattr(cfg, f.name) for f in dataclasses.fields(cfg) if _inline(f)]
