"""Typed config fields: declared types, bounds and choices, checked with dotted paths."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import pytest

from layered_atm.validation import ConfigError, build, check_fields, spec


@dataclass(frozen=True)
class Inner:
    rate_s: float = spec(1.0, gt=0)
    count: int = spec(2, ge=1, le=10)
    mode: Literal["a", "b"] = "a"
    label: str | None = None

    def validate(self) -> None:
        if self.mode == "b" and self.count < 2:
            raise ConfigError("count must be >= 2 in mode 'b'")


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    window: tuple[float, float] = (0.0, 1.0)
    sizes: tuple[int, ...] = (1, 2)
    weights: dict[str, float] = field(default_factory=dict)
    on: bool = True
    kind: str = spec("x", choices=("x", "y"))


def test_defaults_pass_and_nested_mappings_build():
    check_fields(Outer())
    o = build(
        Outer,
        {
            "inner": {"rate_s": 2, "mode": "b"},
            "window": [0.1, 0.5],
            "sizes": [3, 4, 5],
            "weights": {"w": 1},
        },
    )
    assert o.inner == Inner(rate_s=2, mode="b")
    assert o.window == (0.1, 0.5) and o.sizes == (3, 4, 5)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"inner": {"rate_s": "fast"}}, "inner.rate_s='fast' must be a number"),
        ({"inner": {"rate_s": math.nan}}, "inner.rate_s=nan must be finite"),
        ({"inner": {"rate_s": -1}}, "inner.rate_s=-1 must be > 0"),
        ({"inner": {"rate_s": True}}, "inner.rate_s=True must be a number"),
        ({"inner": {"count": 2.0}}, "inner.count=2.0 must be an integer"),
        ({"inner": {"count": 11}}, "inner.count=11 must be <= 10"),
        ({"inner": {"mode": "c"}}, "inner.mode='c' is not allowed; choose one of ['a', 'b']"),
        ({"inner": {"label": 5}}, "inner.label=5 must be a string or null"),
        ({"inner": {"mode": "b", "count": 1}}, "count must be >= 2 in mode 'b'"),
        ({"inner": 5}, "inner=5 must be a mapping of Inner fields"),
        ({"inner": {"nope": 1}}, "unknown inner field 'nope'"),
        ({"window": [0.1]}, "must be a list of 2 values"),
        ({"window": "ab"}, "window='ab' must be a list"),
        ({"sizes": [1, "x"]}, "sizes[1]='x' must be an integer"),
        ({"weights": 5}, "weights=5 must be a mapping"),
        ({"weights": {"w": "x"}}, "weights.w='x' must be a number"),
        ({"on": "yes"}, "on='yes' must be true or false"),
        ({"kind": "z"}, "kind='z' is not allowed; choose one of ['x', 'y']"),
        ([], "Outer=[] must be a mapping of Outer fields"),
    ],
)
def test_bad_values_are_named_by_their_dotted_path(data, message):
    with pytest.raises(ConfigError) as exc:
        build(Outer, data)
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_a_path_prefixes_every_message():
    with pytest.raises(ConfigError, match=r"^cfg\.inner\.count=0 must be >= 1$"):
        build(Outer, {"inner": {"count": 0}}, "cfg")


def test_huge_values_are_cut_in_messages():
    with pytest.raises(ConfigError) as exc:
        build(Outer, {"inner": {"label": list(range(10**5))}})
    assert len(str(exc.value)) < 200


@dataclass(frozen=True)
class WithDefault:
    inner: Inner = field(default_factory=lambda: Inner(rate_s=5.0, count=3))


def test_a_nested_mapping_overrides_the_enclosing_default():
    o = build(WithDefault, {"inner": {"count": 4}})
    assert o.inner == Inner(rate_s=5.0, count=4)
    assert build(WithDefault, {}).inner == Inner(rate_s=5.0, count=3)


def test_a_nested_mapping_overrides_the_base_value():
    base = WithDefault(inner=Inner(rate_s=9.0, count=7))
    assert build(WithDefault, {"inner": {"count": 8}}, base=base).inner == Inner(9.0, 8)
