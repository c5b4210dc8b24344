"""Config dataclasses whose field docstrings are the CLI help.

A config is a frozen dataclass; the string literal written right after a field is that
field's documentation (as in CleanRL's tyro configs). :func:`field_docs` reads them from the
source with ``ast`` so that the CLI can show them, and :func:`config_from_dict` rebuilds a
config from JSON with a clear error on unknown or mistyped fields.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
from typing import Any, TypeVar, get_type_hints

T = TypeVar("T")


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field name: docstring}`` for a dataclass whose fields carry docstrings."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
        for node, following in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (possibly nested) config dataclass; enums become their values."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            value = config_to_dict(value)
        elif hasattr(value, "value") and hasattr(type(value), "__members__"):
            value = value.value
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def config_from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Rebuild ``cls`` from ``data``; unknown keys and wrong types raise ``ValueError``."""
    names = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; known: {sorted(names)}")
    hints = get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = config_from_dict(hint, value)
        elif isinstance(hint, type) and hasattr(hint, "__members__"):
            value = hint(value)
        elif hint is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        elif hint is tuple or getattr(hint, "__origin__", None) is tuple:
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def coerce_enum(overrides: dict[str, Any], name: str, enum_cls: type) -> None:
    """Replace ``overrides[name]`` (if present and not already an ``enum_cls``) by the member
    of that value, in place; ``ValueError`` naming the field and the allowed values."""
    if name in overrides and not isinstance(overrides[name], enum_cls):
        try:
            overrides[name] = enum_cls(overrides[name])
        except ValueError:
            allowed = [m.value for m in enum_cls]
            raise ValueError(f"{name} must be one of {allowed}, got {overrides[name]!r}") from None


def apply_overrides(config: T, overrides: dict[str, Any], what: str) -> T:
    """``config`` with the fields in ``overrides`` replaced, then ``.validate()``-d; an unknown
    key is a ``ValueError`` naming ``what`` (e.g. "UrbanPursuit") and the known fields."""
    known = {f.name for f in dataclasses.fields(config)}  # type: ignore[arg-type]
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown {what} option(s) {unknown}; known: {sorted(known)}")
    return dataclasses.replace(config, **overrides).validate()  # type: ignore[type-var]
