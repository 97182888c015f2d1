"""City-scale corridor networks, generated from a few parameters (km).

Two kinds (:class:`CityConfig` ``kind``):

**lattice** - ``rows`` east-west streets ``block_km`` apart and ``cols`` north-south
streets crossing them, each street ``lanes`` one-way lanes wide (corridors of
``width_km``, ``lane_spacing_km`` between the lane axes). Lane ``k`` of a street, at the
offset ``o_k = (k - (K - 1) / 2) lane_spacing_km`` from the street's axis, flows in the
positive direction (east, north) for ``k < K / 2`` and in the negative one otherwise (a
one-lane street: alternately by street). A lane is cut into one corridor per block:
each corridor ends ``gap_km`` before the crossing street's outer lanes and the next
begins ``gap_km`` after them, so a junction is a square of side ``W + 2 gap_km`` (``W =
(K - 1) lane_spacing_km`` the street's width); the outer corridors reach ``edge_km``
beyond the outer streets, where each lane is an entry point. Routes: every lane straight
through, and (``turns``) from every lane one route turning at each crossing street, left
and right alternately, onto the lane of that street which flows the chosen way and lies
nearest to the side it comes from (where one does), to the city's edge. A junction is
then a split (the corridor before it leads straight on or into the turn), a merge (the
corridor after it takes the crossing street's lane and the turning traffic) and a
crossing.

**radial** - a hub at the origin with ``spokes`` spokes. On spoke ``s`` (bearing ``2 pi
s / S``) ``lanes`` inbound lanes (offsets ``o_k``) run from ``radius_km`` towards the hub
in corridors of about ``segment_km`` with ``gap_km`` gaps and merge onto one final
approach corridor, from ``hub_km + final_km`` to ``hub_km``; halfway between two inbound
spokes a departure corridor runs from ``hub_km`` to ``hub_km + final_km`` and splits
into ``lanes`` outbound lanes out to ``radius_km``. Routes: each inbound lane to the hub,
and the departure of each spoke onto each of its outbound lanes.

Corridor ids: ``E<r>.<k>.<b>`` (lattice, row street ``r``, lane ``k``, block ``b`` in flight
order), ``N<c>.<k>.<b>`` (column street ``c``), ``I<s>.<k>.<b>``, ``F<s>``, ``D<s>``,
``O<s>.<k>.<b>`` (radial inbound, final approach, departure, outbound).

A network file may hold ``generator: {kind: lattice, ...}`` (with ``name`` and, as any
network file, ``goal_offset_km``) instead of corridors and routes
(:func:`layered_atm.network.network_from_dict`); ``load_network("city")`` loads the
shipped example, a lattice sized for 10,000 aircraft (``layered_atm/networks/city.yaml``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from layered_atm.network import DEFAULT_GOAL_OFFSET_KM, Corridor, Network
from layered_atm.validation import ConfigError, build, check_fields, spec

CITY_KINDS = ("lattice", "radial")
MAX_CORRIDORS = 100_000  # a generator asking for more is refused before building

Point = tuple[float, float]


@dataclass(frozen=True)
class CityConfig:
    """The parameters of a generated network (module docstring; lengths in km).

    Shared: ``kind``, ``lanes`` per street or spoke, ``lane_spacing_km`` between lane
    axes, ``width_km`` of every corridor, ``gap_km`` at every junction. Lattice:
    ``rows``, ``cols``, ``block_km``, ``edge_km``, ``turns``. Radial: ``spokes``,
    ``radius_km``, ``hub_km``, ``final_km``, ``segment_km``."""

    kind: str = spec("lattice", choices=CITY_KINDS)
    lanes: int = spec(4, ge=1, le=64)
    lane_spacing_km: float = spec(0.3, gt=0)
    width_km: float = spec(0.2, gt=0)
    gap_km: float = spec(0.5, gt=0)
    rows: int = spec(4, ge=1, le=200)
    cols: int = spec(4, ge=1, le=200)
    block_km: float = spec(4.0, gt=0)
    edge_km: float = spec(2.0, gt=0)
    turns: bool = True
    spokes: int = spec(8, ge=2, le=360)
    radius_km: float = spec(20.0, gt=0)
    hub_km: float = spec(2.0, gt=0)
    final_km: float = spec(1.0, gt=0)
    segment_km: float = spec(3.0, gt=0)

    def validate(self, where: str = "generator") -> None:
        """Raise :class:`ConfigError` naming the field (``generator.lanes``) that is not
        of its type or bounds, or a geometry in which corridors would overlap."""
        check_fields(self, where)
        p = where + "."
        if self.width_km > self.lane_spacing_km and self.lanes > 1:
            raise ConfigError(
                f"{p}width_km={self.width_km} must be <= lane_spacing_km="
                f"{self.lane_spacing_km} (neighbouring lanes would overlap)"
            )
        street = (self.lanes - 1) * self.lane_spacing_km + self.width_km
        if self.kind == "lattice":
            if self.block_km <= street + 2.0 * self.gap_km:
                raise ConfigError(
                    f"{p}block_km={self.block_km} must exceed the junction size "
                    f"{street + 2.0 * self.gap_km:.3f} km (street width + 2 gap_km)"
                )
            if self.edge_km <= 0.5 * street + self.gap_km:
                raise ConfigError(
                    f"{p}edge_km={self.edge_km} must exceed half a street plus gap_km "
                    f"({0.5 * street + self.gap_km:.3f} km)"
                )
        else:
            inner = self.hub_km + self.final_km + self.gap_km
            # inbound and outbound lanes alternate around the circle of radius `inner`
            if math.pi * inner / self.spokes <= street:
                raise ConfigError(
                    f"{p}hub_km={self.hub_km} is too small for {self.spokes} spokes of "
                    f"{self.lanes} lanes (their lanes would overlap near the hub)"
                )
            if self.radius_km <= inner + self.segment_km:
                raise ConfigError(
                    f"{p}radius_km={self.radius_km} must exceed hub_km + final_km + gap_km "
                    f"+ segment_km ({inner + self.segment_km:.3f} km)"
                )
        if self.corridor_count() > MAX_CORRIDORS:
            raise ConfigError(
                f"{where}: {self.corridor_count()} corridors exceed the limit of {MAX_CORRIDORS}"
            )

    def corridor_count(self) -> int:
        """The number of corridors the network will have."""
        if self.kind == "lattice":
            return self.lanes * (self.rows * (self.cols + 1) + self.cols * (self.rows + 1))
        return self.spokes * (2 * self.lanes * self._segments() + 2)

    def _segments(self) -> int:
        """Corridors per radial lane."""
        span = self.radius_km - self.hub_km - self.final_km - self.gap_km
        return max(1, int(span // (self.segment_km + self.gap_km)))

    @classmethod
    def from_dict(cls, data: Any, where: str = "generator") -> CityConfig:  # noqa: ANN401
        """A validated config from a mapping (parsed YAML); unknown keys are named."""
        cfg = build(cls, data, where)
        cfg.validate(where)
        return cfg


def _offsets(cfg: CityConfig) -> list[float]:
    return [(k - 0.5 * (cfg.lanes - 1)) * cfg.lane_spacing_km for k in range(cfg.lanes)]


def _direction(cfg: CityConfig, street: int, lane: int) -> int:
    """+1 or -1: whether the lane flows along its street's positive axis."""
    if cfg.lanes == 1:
        return 1 if street % 2 == 0 else -1
    return 1 if lane < cfg.lanes / 2 else -1


class _Lattice:
    """The lattice's corridors, addressed by (axis, street, lane, block in flight order)."""

    def __init__(self, cfg: CityConfig) -> None:
        self.cfg = cfg
        self.off = _offsets(cfg)
        half = 0.5 * (cfg.lanes - 1) * cfg.lane_spacing_km
        self.corridors: list[Corridor] = []
        self.ids: dict[tuple[int, int, int, int], str] = {}
        for axis, (count, across) in enumerate(((cfg.rows, cfg.cols), (cfg.cols, cfg.rows))):
            cross = [j * cfg.block_km for j in range(across)]  # crossing streets' axes
            # block boundaries along the street: lane cut before and after each crossing
            starts = [-cfg.edge_km] + [c + half + cfg.gap_km for c in cross]
            ends = [c - half - cfg.gap_km for c in cross] + [cross[-1] + cfg.edge_km]
            for s in range(count):
                for k in range(cfg.lanes):
                    d = _direction(cfg, s, k)
                    blocks = list(zip(starts, ends))
                    if d < 0:
                        blocks = [(b, a) for a, b in reversed(blocks)]
                    for b, (a0, a1) in enumerate(blocks):
                        cid = f"{'EN'[axis]}{s}.{k}.{b}"
                        self.ids[(axis, s, k, b)] = cid
                        self.corridors.append(
                            Corridor(
                                cid,
                                self.point(axis, s, k, a0),
                                self.point(axis, s, k, a1),
                                cfg.width_km,
                            )
                        )

    def point(self, axis: int, street: int, lane: int, along: float) -> Point:
        """The point ``along`` km on lane ``lane`` of street ``street`` of ``axis``."""
        across = street * self.cfg.block_km + self.off[lane]
        return (along, across) if axis == 0 else (across, along)

    def lane(self, axis: int, street: int, lane: int) -> list[str]:
        n = (self.cfg.cols if axis == 0 else self.cfg.rows) + 1
        return [self.ids[(axis, street, lane, b)] for b in range(n)]

    def routes(self) -> list[tuple[str, ...]]:
        cfg = self.cfg
        out: list[tuple[str, ...]] = []
        for axis, (count, across) in enumerate(((cfg.rows, cfg.cols), (cfg.cols, cfg.rows))):
            for s in range(count):
                for k in range(cfg.lanes):
                    ids = self.lane(axis, s, k)
                    out.append(tuple(ids))
                    if not cfg.turns:
                        continue
                    d = _direction(cfg, s, k)
                    for b in range(across):  # the b-th crossing street in flight order
                        c = b if d > 0 else across - 1 - b
                        rest = self._turn(axis, s, d, c, b)
                        if rest:
                            out.append(tuple(ids[: b + 1]) + rest)
        return out

    def _turn(self, axis: int, street: int, d: int, c: int, b: int) -> tuple[str, ...]:
        """The rest of a route turning from ``street`` (direction ``d``) onto the crossing
        street ``c``: left at even ``b``, right at odd (empty where no lane of ``c``
        flows that way)."""
        cfg = self.cfg
        other = 1 - axis
        # left of +x is +y; left of +y is -x
        left = d if axis == 0 else -d
        want = left if b % 2 == 0 else -left
        lanes = [k for k in range(cfg.lanes) if _direction(cfg, c, k) == want]
        if not lanes:  # a one-lane street flowing the other way: no turn here
            return ()
        # nearest to the side the aircraft comes from: smallest offset when it flies +
        # along its street (which is the crossing street's across-axis)
        lane = min(lanes) if d > 0 else max(lanes)
        ids = self.lane(other, c, lane)
        # the crossing lane's first block beyond this street, in its flight order
        beyond = street + 1 if want > 0 else (cfg.rows if axis == 0 else cfg.cols) - street
        return tuple(ids[beyond:])


def _radial(cfg: CityConfig) -> tuple[list[Corridor], list[tuple[str, ...]]]:
    off = _offsets(cfg)
    n = cfg._segments()
    inner = cfg.hub_km + cfg.final_km
    # n corridors of length L and n - 1 gaps span radius - inner - gap
    length = (cfg.radius_km - inner - cfg.gap_km - (n - 1) * cfg.gap_km) / n
    step = length + cfg.gap_km
    corridors: list[Corridor] = []
    routes: list[tuple[str, ...]] = []

    def at(bearing: float, r: float, o: float) -> Point:
        c, s = math.cos(bearing), math.sin(bearing)
        return (r * c - o * s, r * s + o * c)

    for sp in range(cfg.spokes):
        b_in = 2.0 * math.pi * sp / cfg.spokes
        b_out = b_in + math.pi / cfg.spokes
        final = Corridor(f"F{sp}", at(b_in, inner, 0.0), at(b_in, cfg.hub_km, 0.0), cfg.width_km)
        dep = Corridor(f"D{sp}", at(b_out, cfg.hub_km, 0.0), at(b_out, inner, 0.0), cfg.width_km)
        corridors += [final, dep]
        for k, o in enumerate(off):
            ids_in, ids_out = [], []
            for j in range(n):  # block j from the outside in (inbound), inside out (outbound)
                r_out = cfg.radius_km - j * step
                r_in = r_out - length
                cid = f"I{sp}.{k}.{j}"
                corridors.append(Corridor(cid, at(b_in, r_out, o), at(b_in, r_in, o), cfg.width_km))
                ids_in.append(cid)
                r0 = inner + cfg.gap_km + j * step
                cid = f"O{sp}.{k}.{j}"
                corridors.append(
                    Corridor(cid, at(b_out, r0, o), at(b_out, r0 + length, o), cfg.width_km)
                )
                ids_out.append(cid)
            routes.append(tuple(ids_in) + (final.id,))
            routes.append((dep.id,) + tuple(ids_out))
    return corridors, routes


def city_network(
    cfg: CityConfig, name: str = "city", goal_offset_km: float = DEFAULT_GOAL_OFFSET_KM
) -> Network:
    """The network of ``cfg`` (module docstring), validated first."""
    cfg.validate()
    if cfg.kind == "lattice":
        lat = _Lattice(cfg)
        corridors, routes = lat.corridors, lat.routes()
    else:
        corridors, routes = _radial(cfg)
    return Network(name, tuple(corridors), tuple(routes), goal_offset_km=goal_offset_km)


def generated_network(data: dict[str, Any], source: str) -> Network:
    """The network of a network file's mapping with a ``generator`` key (module
    docstring): ``name``, ``generator`` and optionally ``goal_offset_km`` and
    ``description``; errors name the field."""
    allowed = {"name", "generator", "goal_offset_km", "description"}
    unknown = set(data) - allowed
    if unknown:
        raise ConfigError(
            f"{source}: unknown keys {sorted(unknown)} beside generator; allowed {sorted(allowed)}"
        )
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}: 'name' must be a non-empty string")
    goal = data.get("goal_offset_km", DEFAULT_GOAL_OFFSET_KM)
    if isinstance(goal, bool) or not isinstance(goal, (int, float)) or not goal > 0:
        raise ConfigError(f"{source}: goal_offset_km must be a number > 0, got {goal!r}")
    try:
        cfg = CityConfig.from_dict(data["generator"])
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return city_network(cfg, name, float(goal))
