"""Config dataclasses whose field docstrings are the CLI help.

A config is a frozen dataclass; the string literal written right after a field is that
field's documentation (as in CleanRL's tyro configs). :func:`field_docs` reads them from the
source with ``ast`` so that the CLI can show them, and :func:`config_from_dict` rebuilds a
config from JSON with a clear error on unknown or mistyped fields.

Every config goes through one typed check, :func:`check_field_types`, whatever built it (a
constructor call, env kwargs, ``--set``/``--env-set`` strings, a checkpoint's JSON): a field's
value must be of its annotated type, so a string is never a bool or a number, a float is never
an int, NaN and inf are never a float field's value, and an enum field names its allowed
values. A field may declare its range once, in its annotation (``Annotated[float, Range(0,
100)]``), and the same check enforces it. :func:`parse_field_value` reads a command-line string
against the field's type with the same rules.
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import functools
import inspect
import math
import textwrap
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

import numpy as np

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


@dataclass(frozen=True)
class Range:
    """The allowed interval of a numeric config field, declared in its annotation:
    ``density: Annotated[float, Range(0, 100)]``; ``None`` leaves a side open, ``*_open`` makes
    the bound exclusive. :func:`check_field_types` enforces it."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def contains(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return not (
            self.high is not None and (value >= self.high if self.high_open else value > self.high)
        )

    def __str__(self) -> str:
        low = "-inf" if self.low is None else f"{self.low:g}"
        high = "inf" if self.high is None else f"{self.high:g}"
        left = "(" if self.low_open or self.low is None else "["
        right = ")" if self.high_open or self.high is None else "]"
        return f"{left}{low}, {high}{right}"


POSITIVE = Range(0, None, low_open=True)
"""``> 0``."""
NON_NEGATIVE = Range(0, None)
"""``>= 0``."""
UNIT = Range(0, 1)
"""``[0, 1]``."""


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT32_TINY = float(np.finfo(np.float32).tiny)


def _is_real(value: Any) -> bool:
    """A finite int or float that float32 holds (the envs' state is float32: a larger value
    would become inf in the first tensor it enters, a nonzero one below float32's smallest
    normal number 0 or a denormal)."""
    return (
        (_is_int(value) or isinstance(value, float | np.floating))
        and math.isfinite(value)
        and (value == 0 or FLOAT32_TINY <= abs(value) <= FLOAT32_MAX)
    )


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) is typing.Annotated:
        return _type_name(typing.get_args(hint)[0])
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")


def _matches(hint: Any, value: Any) -> bool:
    """Whether ``value`` is of type ``hint`` in the strict sense of :func:`check_field_types`
    (ranges not checked)."""
    origin = typing.get_origin(hint)
    if origin is typing.Annotated:
        return _matches(typing.get_args(hint)[0], value)
    if hint is Any or hint is object:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_matches(arm, value) for arm in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool | np.bool_)
    if hint is int:
        return _is_int(value)
    if hint is float:
        return _is_real(value)
    if hint is str:
        return isinstance(value, str)
    if hint is Path:
        return isinstance(value, Path)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(args[0], v) for v in value)
        if len(args) != len(value):
            return False
        return all(_matches(a, v) for a, v in zip(args, value, strict=True))
    if origin is typing.Literal:
        return value in typing.get_args(hint)
    if origin is not None:  # dict[...], list[...], Callable[...]: containers we do not inspect
        return isinstance(value, origin)
    if isinstance(hint, type):
        return isinstance(value, hint)
    return True


def _base(hint: Any) -> Any:
    """``T`` of ``Annotated[T, ...]``; else ``hint``."""
    return typing.get_args(hint)[0] if typing.get_origin(hint) is typing.Annotated else hint


def _ranges(hint: Any) -> list[Range]:
    if typing.get_origin(hint) is typing.Annotated:
        return [m for m in typing.get_args(hint)[1:] if isinstance(m, Range)]
    return []


def _enum_of(hint: Any) -> type[enum.Enum] | None:
    """The enum class of ``hint`` (``E`` or ``E | None``), else None."""
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return hint
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        for arm in typing.get_args(hint):
            if isinstance(arm, type) and issubclass(arm, enum.Enum):
                return arm
    return None


@functools.cache
def _field_hints(cls: type) -> dict[str, Any]:
    hints = get_type_hints(cls, include_extras=True)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def check_field_types(config: Any) -> None:
    """``ValueError`` naming the first field of a config dataclass whose value is not of its
    annotated type or outside its declared :class:`Range`.

    A bool field takes only a bool; an int field an int (not a bool, not 2.0); a float field a
    finite int or float (not a bool, not NaN or inf); a str field a str; an enum field a member
    (the message lists the allowed values); a ``tuple[T, ...]`` a tuple of T; a nested config
    an instance of its class (checked in turn); ``X | None`` None or an X.
    """
    for name, hint in _field_hints(type(config)).items():
        value = getattr(config, name)
        where = f"{type(config).__name__}.{name}"
        got = f"got {value!r} ({type(value).__name__})"
        if not _matches(hint, value):
            enum_cls = _enum_of(hint)
            if enum_cls is not None:
                allowed = ", ".join(repr(m.value) for m in enum_cls)
                raise ValueError(f"{where} must be one of {allowed} (a {enum_cls.__name__}), {got}")
            if (
                _base(hint) is float
                and isinstance(value, int | float)
                and not isinstance(value, bool)
            ):
                raise ValueError(f"{where} must be finite and within float32's range, {got}")
            raise ValueError(f"{where} must be of type {_type_name(hint)}, {got}")
        for allowed in _ranges(hint):
            if value is not None and not allowed.contains(value):
                raise ValueError(f"{where} must be in {allowed}, got {value!r}")
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_field_types(value)


MAX_SUBSTEPS = 100
"""Most physics steps per agent step a task config may ask for (``physics_hz / agent_hz``):
beyond it one ``step`` would run for seconds (a likely unit mistake, e.g. kHz for Hz)."""


def check_substeps(config: Any) -> int:
    """``physics_hz / agent_hz`` of ``config`` as an int in ``[1, MAX_SUBSTEPS]``, or
    ``ValueError`` naming both fields (the ratio must be a whole number)."""
    ratio = config.physics_hz / config.agent_hz
    if abs(ratio - round(ratio)) > 1e-9 or not 1 <= round(ratio) <= MAX_SUBSTEPS:
        raise ValueError(
            f"physics_hz ({config.physics_hz}) must be a whole multiple of agent_hz "
            f"({config.agent_hz}), from 1 to {MAX_SUBSTEPS} physics steps per agent step"
        )
    return round(ratio)


def parse_field_value(cls: type, name: str, raw: str) -> Any:
    """``raw`` (a command-line string such as ``--set NAME=VALUE``'s) as a value of field
    ``name`` of config class ``cls``, by the field's annotated type.

    ``true``/``false``/``1``/``0`` for a bool; an integer literal for an int (``2.7`` and
    ``1e3`` are refused rather than truncated); a finite number for a float; comma-separated
    items for a tuple; an enum member's value. Raises ``ValueError`` naming the field, the
    expected type and the raw text.
    """
    hints = _field_hints(cls)
    if name not in hints:
        raise ValueError(f"{cls.__name__} has no field {name!r}; known: {sorted(hints)}")
    hint = hints[name]
    if typing.get_origin(hint) is typing.Annotated:
        hint = typing.get_args(hint)[0]
    union = typing.get_origin(hint) in (typing.Union, types.UnionType)
    arms = typing.get_args(hint) if union else (hint,)
    if type(None) in arms and raw.strip().lower() in ("none", "null"):
        return None
    errors = []
    for arm in (a for a in arms if a is not type(None)):
        try:
            return _parse_as(arm, raw.strip())
        except ValueError as exc:
            errors.append(str(exc))
    raise ValueError(f"bad value {raw!r} for {name} ({cls.__name__}): {'; '.join(errors)}")


def parse_assignments(cls: type, items: list[str] | tuple[str, ...], flag: str) -> dict[str, Any]:
    """``["NAME=VALUE", ...]`` (repeated ``flag`` items such as ``--set``) -> ``{NAME: value}``,
    each value parsed by :func:`parse_field_value` against config class ``cls``; ``ValueError``
    naming ``flag`` for an item without ``=``, an unknown field or a bad value."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"{flag} expects NAME=VALUE, got {item!r}")
        try:
            out[key.strip()] = parse_field_value(cls, key.strip(), raw.strip())
        except ValueError as exc:
            raise ValueError(f"{flag}: {exc}") from None
    return out


def _parse_as(hint: Any, raw: str) -> Any:
    if hint is bool:
        if raw.lower() not in ("true", "false", "1", "0"):
            raise ValueError("expected true or false")
        return raw.lower() in ("true", "1")
    if hint is int:
        try:
            return int(raw, 10)
        except ValueError:
            raise ValueError("expected an integer") from None
    if hint is float:
        try:
            value = float(raw)
        except ValueError:
            raise ValueError("expected a number") from None
        if not math.isfinite(value):
            raise ValueError("expected a finite number")
        return value
    if hint is str:
        return raw
    if hint is Path:
        return Path(raw)
    if typing.get_origin(hint) is typing.Literal:
        for allowed in typing.get_args(hint):
            if str(allowed) == raw:
                return allowed
        raise ValueError(f"expected one of {', '.join(repr(a) for a in typing.get_args(hint))}")
    enum_cls = _enum_of(hint)
    if enum_cls is not None:
        try:
            return enum_cls(raw)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in enum_cls)
            raise ValueError(f"expected one of {allowed}") from None
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        items = [item.strip() for item in raw.split(",") if item.strip()]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_parse_as(args[0], item) for item in items)
        if len(items) != len(args):
            raise ValueError(f"expected {len(args)} comma-separated values")
        return tuple(_parse_as(a, item) for a, item in zip(args, items, strict=True))
    raise ValueError(f"a {_type_name(hint)} cannot be set from the command line")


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
    hints = _field_hints(type(config))
    overrides = dict(overrides)
    for name, value in overrides.items():
        nested = getattr(config, name)
        if isinstance(value, dict) and dataclasses.is_dataclass(nested):
            # a nested config given as a dict (JSON, YAML): its fields replace the current ones
            overrides[name] = apply_overrides(nested, value, f"{what}.{name}")
        elif isinstance(value, list) and typing.get_origin(hints[name]) is tuple:
            overrides[name] = tuple(value)
    updated = dataclasses.replace(config, **overrides)
    check_field_types(updated)
    return updated.validate() if hasattr(updated, "validate") else updated  # type: ignore
