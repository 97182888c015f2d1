"""Input checks that name the offending field and the allowed values."""

from __future__ import annotations

import math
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
