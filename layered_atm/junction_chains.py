"""Randomly drawn junction networks: held-out corridor networks for zero-shot validation.

Two families: *chains* (corridors in series, one route) and *merges* (streams that
converge onto one trunk, several routes; :func:`junction_merge`).

A chain is ``legs`` corridors flown one after the other. Corridor ``i`` has heading
``h_i``, length ``L_i`` and the chain's width ``w``; the junction after it turns by
``tau_i`` and its gap (exit gate to next entry gate) of length ``g_i`` bisects the turn,
as at the paper's junctions::

    exit_i      = entry_i + L_i (cos h_i, sin h_i)
    entry_{i+1} = exit_i + g_i (cos(h_i + tau_i / 2), sin(h_i + tau_i / 2))
    h_{i+1}     = h_i + tau_i

with ``L_i`` in ``length_km``, ``g_i`` in ``gap_km``, ``|tau_i|`` in ``turn_deg`` (random
sign), ``w`` in ``width_km`` and ``h_0`` uniform. One route flies the whole chain.

A merge is a trunk chain ``T0 .. T{k-1}`` (drawn as above) that streams join. Two
streams ``S0``, ``S1`` meet at the trunk's first entry gate, arriving from either side
at angles ``phi`` to the trunk (``|phi|`` in ``approach_deg``); a third stream ``S2``
(``streams = 3``) joins at the entry of ``T1``, from the side opposite to ``T0``, like
the second merge of the paper's double merge. A stream whose last corridor has heading
``h_T + phi`` ends where its gap to the trunk entry ``P`` bisects the turn ``-phi``::

    exit_S = P - g (cos(h_T + phi / 2), sin(h_T + phi / 2))

Route ``i`` flies stream ``i`` and then the trunk from its join. Draws whose corridor
axes cross (other than at a shared junction) are redrawn.

The policy is trained on the single corridor only; these networks are *not* the
paper's evaluation networks, so selecting a checkpoint by its score on them is not
tuning on the evaluation networks (:func:`controllers.held_out.validate_transfer`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from layered_atm.network import Corridor, Network
from layered_atm.validation import ConfigError, require_positive

MAX_DRAWS = 100  # redraws of a merge whose corridors cross


@dataclass(frozen=True)
class JunctionChainRanges:
    """Ranges the chains are drawn from (km, degrees)."""

    legs: int = 4
    length_km: tuple[float, float] = (1.2, 2.0)
    gap_km: tuple[float, float] = (0.1, 0.5)
    turn_deg: tuple[float, float] = (0.0, 90.0)
    width_km: tuple[float, float] = (0.2, 0.3)

    def validate(self, where: str = "junction_chains") -> None:
        """Check the ranges; errors name the field as ``<where>.<field>``."""
        if not isinstance(self.legs, int) or self.legs < 2:
            raise ConfigError(f"{where}.legs={self.legs!r} must be an integer >= 2")
        for name in ("length_km", "gap_km", "turn_deg", "width_km"):
            lo, hi = getattr(self, name)
            if name == "turn_deg":
                if not 0.0 <= lo <= hi <= 180.0:
                    raise ConfigError(
                        f"{where}.turn_deg={[lo, hi]} must satisfy 0 <= low <= high <= 180"
                    )
                continue
            require_positive(f"{where}.{name}[0]", lo)
            if hi < lo:
                raise ConfigError(f"{where}.{name}={[lo, hi]}: high must be >= low")


def junction_chain(
    rng: np.random.Generator,
    ranges: JunctionChainRanges | None = None,
    name: str = "junction_chain",
) -> Network:
    """One chain drawn with ``rng`` (see the module docstring)."""
    r = ranges or JunctionChainRanges()
    r.validate()
    width = float(rng.uniform(*r.width_km))
    heading = float(rng.uniform(-math.pi, math.pi))
    entry = (0.0, 0.0)
    corridors = []
    for i in range(r.legs):
        length = float(rng.uniform(*r.length_km))
        exit_ = (entry[0] + length * math.cos(heading), entry[1] + length * math.sin(heading))
        corridors.append(Corridor(f"J{i}", entry, exit_, width))
        turn = math.radians(float(rng.uniform(*r.turn_deg))) * float(rng.choice([-1.0, 1.0]))
        gap = float(rng.uniform(*r.gap_km))
        mid = heading + 0.5 * turn
        entry = (exit_[0] + gap * math.cos(mid), exit_[1] + gap * math.sin(mid))
        heading += turn
    return Network(name, tuple(corridors), (tuple(c.id for c in corridors),))


def _require_count(count: int) -> None:
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise ConfigError(f"count={count!r} must be an integer >= 1")


def junction_chains(
    count: int, seed: int, ranges: JunctionChainRanges | None = None
) -> list[Network]:
    """``count`` chains, the same for the same ``seed``."""
    _require_count(count)
    rng = np.random.default_rng(seed)
    return [junction_chain(rng, ranges, name=f"junction_chain_{seed}_{k}") for k in range(count)]


@dataclass(frozen=True)
class JunctionMergeRanges:
    """Ranges merges are drawn from (km, degrees); lengths, gaps and trunk turns as in
    :class:`JunctionChainRanges`."""

    streams: tuple[int, int] = (2, 3)
    trunk_legs: int = 3
    approach_deg: tuple[float, float] = (20.0, 90.0)
    length_km: tuple[float, float] = (1.2, 2.0)
    gap_km: tuple[float, float] = (0.1, 0.5)
    turn_deg: tuple[float, float] = (0.0, 60.0)
    width_km: tuple[float, float] = (0.2, 0.3)

    def validate(self) -> None:
        lo, hi = self.streams
        if not (isinstance(lo, int) and isinstance(hi, int) and 2 <= lo <= hi <= 3):
            raise ConfigError(
                f"junction_merges.streams={[lo, hi]} must be integers with 2 <= low <= high <= 3"
            )
        if not isinstance(self.trunk_legs, int) or self.trunk_legs < 2:
            raise ConfigError(
                f"junction_merges.trunk_legs={self.trunk_legs!r} must be an integer >= 2"
            )
        lo, hi = self.approach_deg
        if not 0.0 < lo <= hi <= 120.0:
            raise ConfigError(
                f"junction_merges.approach_deg={[lo, hi]} must satisfy 0 < low <= high <= 120"
            )
        self.trunk().validate("junction_merges")

    def trunk(self) -> JunctionChainRanges:
        """The ranges of the trunk chain."""
        return JunctionChainRanges(
            legs=self.trunk_legs,
            length_km=self.length_km,
            gap_km=self.gap_km,
            turn_deg=self.turn_deg,
            width_km=self.width_km,
        )


Point = tuple[float, float]


def _segments_cross(p1: Point, p2: Point, q1: Point, q2: Point) -> bool:
    """Whether segments p1-p2 and q1-q2 properly intersect (km points)."""

    def orient(a: Point, b: Point, c: Point) -> float:
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return d1 * d2 < 0 and d3 * d4 < 0


def _stream(
    sid: str, trunk: Corridor, phi: float, length: float, gap: float, width: float
) -> Corridor:
    """The stream corridor that reaches ``trunk``'s entry gate at angle ``phi`` (rad)."""
    h = trunk.heading_rad
    exit_ = (
        trunk.entry_km[0] - gap * math.cos(h + 0.5 * phi),
        trunk.entry_km[1] - gap * math.sin(h + 0.5 * phi),
    )
    entry = (exit_[0] - length * math.cos(h + phi), exit_[1] - length * math.sin(h + phi))
    return Corridor(sid, entry, exit_, width)


def _draw_merge(rng: np.random.Generator, r: JunctionMergeRanges, name: str) -> Network | None:
    """One draw of a merge; None if two corridor axes cross."""
    trunk_net = junction_chain(rng, r.trunk())
    width = trunk_net.corridors[0].width_km
    trunk = tuple(
        Corridor(f"T{i}", c.entry_km, c.exit_km, width) for i, c in enumerate(trunk_net.corridors)
    )
    n_streams = int(rng.integers(r.streams[0], r.streams[1] + 1))
    sides = [1.0, -1.0]
    joins = [0, 0]
    if n_streams == 3:
        before = math.remainder(trunk[0].heading_rad - trunk[1].heading_rad, 2 * math.pi)
        sides.append(-math.copysign(1.0, before) if before else float(rng.choice([-1.0, 1.0])))
        joins.append(1)
    streams = []
    for k, (side, join) in enumerate(zip(sides, joins)):
        phi = side * math.radians(float(rng.uniform(*r.approach_deg)))
        streams.append(
            _stream(
                f"S{k}",
                trunk[join],
                phi,
                float(rng.uniform(*r.length_km)),
                float(rng.uniform(*r.gap_km)),
                width,
            )
        )
    axes = [(c.entry_km, c.exit_km) for c in streams + list(trunk)]
    if any(_segments_cross(*a, *b) for i, a in enumerate(axes) for b in axes[i + 1 :]):
        return None
    routes = tuple((s.id,) + tuple(c.id for c in trunk[j:]) for s, j in zip(streams, joins))
    return Network(name, tuple(streams) + trunk, routes)


def junction_merge(
    rng: np.random.Generator,
    ranges: JunctionMergeRanges | None = None,
    name: str = "junction_merge",
) -> Network:
    """One merge drawn with ``rng`` (see the module docstring)."""
    r = ranges or JunctionMergeRanges()
    r.validate()
    for _ in range(MAX_DRAWS):
        net = _draw_merge(rng, r, name)
        if net is not None:
            return net
    raise ConfigError(
        f"junction_merges: no merge without crossing corridors in {MAX_DRAWS} "
        "draws; narrow approach_deg or turn_deg"
    )


def junction_merges(
    count: int, seed: int, ranges: JunctionMergeRanges | None = None
) -> list[Network]:
    """``count`` merges, the same for the same ``seed``."""
    _require_count(count)
    rng = np.random.default_rng(seed)
    return [junction_merge(rng, ranges, name=f"junction_merge_{seed}_{k}") for k in range(count)]
