"""Input checks that name the offending field and the allowed values.

Two kinds: ``require_*`` check one value; :func:`check_fields` and :func:`build` check
a whole (nested) config dataclass from its declared field types and the bounds its
fields declare with :func:`spec`, naming a bad field by its dotted path
(``env.dynamics.dt_s=-1 must be > 0``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import reprlib
import types
import typing
from collections.abc import Iterable
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A configuration or input value is outside what the toolkit accepts."""


def require_choice(field: str, value: Any, allowed: Iterable[Any]) -> None:
    allowed = tuple(allowed)
    if value not in allowed:
        raise ConfigError(f"{field}={value!r} is not allowed; choose one of {list(allowed)}")


def require_finite(field: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{field}={value!r} must be a number") from None
    if not math.isfinite(x):
        raise ConfigError(f"{field}={value!r} must be finite")
    return x


def require_positive(field: str, value: Any, allow_zero: bool = False) -> float:
    x = require_finite(field, value)
    if x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{field}={value!r} must be {bound}")
    return x


def require_range(field: str, value: Any, lo: float, hi: float) -> float:
    x = require_finite(field, value)
    if not lo <= x <= hi:
        raise ConfigError(f"{field}={value!r} must lie in [{lo}, {hi}]")
    return x


def require_whole_steps(field: str, value: float, dt_s: float) -> None:
    """``value`` (s) must be a whole number of time steps of ``dt_s`` (s)."""
    steps = value / dt_s
    if abs(steps - round(steps)) > 1e-9:
        raise ConfigError(
            f"{field}={value!r} must be a whole number of time steps (dynamics.dt_s = {dt_s})"
        )


def require_array(field: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """Return ``value`` as a float array of the given shape (None = any size), finite."""
    arr = np.asarray(value, dtype=np.float64)
    ok = arr.ndim == len(shape) and all(s is None or s == n for s, n in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ConfigError(f"{field} has shape {arr.shape}; expected {want}")
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ConfigError(f"{field} contains NaN or infinite values (first at index {bad})")
    return arr


# ---------------------------------------------------------------------------- typed fields
_TYPE_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
_BOUND_TEXT = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def spec(
    default: Any = dataclasses.MISSING,
    *,
    default_factory: Any = dataclasses.MISSING,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: Iterable[Any] | None = None,
) -> Any:  # noqa: ANN401
    """A dataclass field whose value :func:`check_fields` bounds (``gt``, ``ge``, ``lt``,
    ``le``) or restricts to ``choices``, besides checking its declared type."""
    meta = {k: v for k, v in (("gt", gt), ("ge", ge), ("lt", lt), ("le", le)) if v is not None}
    if choices is not None:
        meta["choices"] = tuple(choices)
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def _short(value: Any) -> str:  # noqa: ANN401
    return reprlib.repr(value)


def check_scalar(name: str, value: Any, tp: type, alternative: str = "") -> None:  # noqa: ANN401
    """``value`` is a ``tp`` (bool, int, float or str): an int counts as a float, a bool
    never as a number, a float must be finite; ``alternative`` extends the message."""
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    elif tp in _TYPE_WORDS:
        ok = isinstance(value, tp)
    else:
        ok = isinstance(value, tp)
        if not ok:
            raise ConfigError(f"{name}={_short(value)} must be a {tp.__name__}{alternative}")
    if not ok:
        raise ConfigError(f"{name}={_short(value)} must be {_TYPE_WORDS[tp]}{alternative}")
    if tp is float and not math.isfinite(value):
        raise ConfigError(f"{name}={value!r} must be finite")


def check_value(name: str, value: Any, tp: Any) -> None:  # noqa: ANN401
    """Raise :class:`ConfigError` naming ``name`` (a dotted path) and the expected type
    unless ``value`` fits the declared type ``tp``: bool, int, float, str, ``X | None``,
    ``Literal[...]``, ``tuple[X, Y]`` (fixed length) or ``tuple[X, ...]``,
    ``dict[str, X]``, or a dataclass (its fields checked in turn, :func:`check_fields`)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"{name}: only 'X | None' unions are supported, not {tp}")
        if dataclasses.is_dataclass(inner[0]):
            check_value(name, value, inner[0])
        elif typing.get_origin(inner[0]) is None:
            check_scalar(name, value, inner[0], " or null")
        else:
            check_value(name, value, inner[0])
    elif origin is typing.Literal:
        if value not in args or isinstance(value, bool) != any(isinstance(a, bool) for a in args):
            raise ConfigError(f"{name}={_short(value)} is not allowed; choose one of {list(args)}")
    elif origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name}={_short(value)} must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            for i, v in enumerate(value):
                check_value(f"{name}[{i}]", v, args[0])
            return
        if len(value) != len(args):
            raise ConfigError(f"{name}={_short(value)} must be a list of {len(args)} values")
        for i, (v, a) in enumerate(zip(value, args)):
            check_value(f"{name}[{i}]", v, a)
    elif origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{name}={_short(value)} must be a mapping")
        for k, v in value.items():
            check_scalar(f"{name} key {k!r}", k, args[0])
            check_value(f"{name}.{k}", v, args[1])
    elif dataclasses.is_dataclass(tp):
        if not isinstance(value, tp):
            raise ConfigError(f"{name}={_short(value)} must be a mapping of {tp.__name__} fields")
        check_fields(value, name)
    else:
        check_scalar(name, value, tp)


def _check_metadata(name: str, value: Any, meta: Any) -> None:  # noqa: ANN401
    if value is None:
        return
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(
            f"{name}={_short(value)} is not allowed; choose one of {list(meta['choices'])}"
        )
    for key, op in _BOUND_TEXT.items():
        if key not in meta:
            continue
        bound = meta[key]
        ok = {"gt": value > bound, "ge": value >= bound, "lt": value < bound, "le": value <= bound}[
            key
        ]
        if not ok:
            raise ConfigError(f"{name}={value!r} must be {op} {bound}")


def check_fields(obj: Any, path: str = "") -> None:  # noqa: ANN401
    """Every field of the dataclass instance ``obj`` is of its declared type and within
    the bounds or choices its :func:`spec` declares; nested dataclass fields are checked
    in turn. Messages name the field by its dotted path (``path`` prefixes them)."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        name = f"{path}.{f.name}" if path else f.name
        value = getattr(obj, f.name)
        check_value(name, value, hints[f.name])
        _check_metadata(name, value, f.metadata)


def _default_of(f: dataclasses.Field) -> Any:  # noqa: ANN401
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def build(cls: type, data: Any, path: str = "", base: Any = None) -> Any:  # noqa: ANN401
    """The dataclass ``cls`` from a mapping (parsed YAML or JSON): unknown keys are an
    error, nested dataclass fields are built from nested mappings, lists become tuples
    where a tuple is declared, every field is checked (:func:`check_fields`) and then
    the instance's own ``validate()`` (cross-field checks) runs. Messages name the
    field by its dotted path, prefixed by ``path``.

    A mapping overrides ``base`` (an instance of ``cls``) where given, else the class
    defaults; a nested mapping overrides that field's value in ``base`` (else the
    enclosing class's default for it), so ``{"env": {"episode_s": 60}}`` keeps every
    other setting of the default ``env``.
    """
    label = path or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(f"{label}={_short(data)} must be a mapping of {cls.__name__} fields")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(f"unknown {label} field {unknown[0]!r}; allowed {list(fields)}")
    kwargs = {}
    for k, v in data.items():
        name = f"{path}.{k}" if path else k
        tp = hints[k]
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        target = (
            tp
            if dataclasses.is_dataclass(tp)
            else (inner[0] if len(inner) == 1 and dataclasses.is_dataclass(inner[0]) else None)
        )
        if target is not None and isinstance(v, dict):
            inner_base = getattr(base, k) if isinstance(base, cls) else _default_of(fields[k])
            v = build(target, v, name, base=inner_base)
        elif typing.get_origin(tp) is tuple and isinstance(v, list):
            v = tuple(v)
        kwargs[k] = v
    obj = dataclasses.replace(base, **kwargs) if isinstance(base, cls) else cls(**kwargs)
    check_fields(obj, path)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj
