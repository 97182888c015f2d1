"""Corridor networks: corridors (rectangles from an entry gate to an exit gate) and routes.

A network file is YAML (coordinates in km, any orientation)::

    name: merge
    goal_offset_km: 0.667        # optional: final goal beyond the last exit gate (default 0.667)
    randomized: false            # optional: true only for the procedurally drawn `single`
    corridors:
      - {id: C0, entry: [x, y], exit: [x, y]}          # width_km optional, default 0.2
      - {id: C1, entry: [x, y], exit: [x, y], width_km: 0.2}
      - {id: C2, entry: [x, y], exit: [x, y]}
    routes:                      # corridor id sequences; first corridor = entry point
      - [C0, C2]
      - {name: R2, corridors: [C1, C2]}                # optional route name

or, for a generated city-scale network (:mod:`layered_atm.city`)::

    name: my_city
    generator: {kind: lattice, rows: 6, cols: 6, lanes: 4, block_km: 4.0}

Spawn and metering are chosen per run (:class:`layered_atm.config.EnvConfig`).

A corridor's **gates** are its entry and exit gate lines cut to the corridor: segments of
width ``w`` through the gate centres, perpendicular to the axis. A route's **shortest
distance** (:meth:`Network.shortest_route_km`, the paper's "shortest distance" of the
route statistics table) is the length of the shortest polyline that passes through every
gate of the route in flight order, from the first entry gate to the last exit gate
(:func:`shortest_path_km`, a second-order cone program with a dual certificate); inside a
corridor such a polyline is the straight segment between its points on the two gates,
which stays inside the rectangle (convex), and in the gaps it is free. It is at most the
gate-centre polyline (:meth:`Network.route_length_km`), which an aircraft beats by cutting
inside the corridors at turns.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import clarabel
import numpy as np
import scipy.sparse

from layered_atm.config import SEPARATION_KM
from layered_atm.input_files import load_yaml, read_text
from layered_atm.validation import ConfigError

DEFAULT_WIDTH_KM = 0.2
DEFAULT_GOAL_OFFSET_KM = 0.667
BUILTIN_NETWORKS = ("single", "merge", "double_merge", "split_merge", "combined", "city")

Point = tuple[float, float]
Segment = tuple[Point, Point]


@dataclass(frozen=True)
class Corridor:
    """A straight corridor from ``entry_km`` to ``exit_km`` (gate centres, km)."""

    id: str
    entry_km: tuple[float, float]
    exit_km: tuple[float, float]
    width_km: float = DEFAULT_WIDTH_KM

    @property
    def length_km(self) -> float:
        return math.dist(self.entry_km, self.exit_km)

    @property
    def heading_rad(self) -> float:
        """Axis direction, entry to exit (rad, 0 = +x, counter-clockwise)."""
        return math.atan2(self.exit_km[1] - self.entry_km[1], self.exit_km[0] - self.entry_km[0])


@dataclass(frozen=True)
class Network:
    """A directed graph of corridors with routes (tuples of corridor ids)."""

    name: str
    corridors: tuple[Corridor, ...]
    routes: tuple[tuple[str, ...], ...]
    route_names: tuple[str, ...] = ()
    goal_offset_km: float = DEFAULT_GOAL_OFFSET_KM
    randomized: bool = False
    _index: dict[str, int] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._index.update({c.id: i for i, c in enumerate(self.corridors)})
        if not self.route_names:
            object.__setattr__(
                self, "route_names", tuple(f"R{i + 1}" for i in range(len(self.routes)))
            )

    def corridor(self, corridor_id: str) -> Corridor:
        try:
            return self.corridors[self._index[corridor_id]]
        except KeyError:
            raise ConfigError(
                f"unknown corridor id {corridor_id!r}; known ids {list(self._index)}"
            ) from None

    def corridor_index(self, corridor_id: str) -> int:
        self.corridor(corridor_id)
        return self._index[corridor_id]

    @property
    def entry_corridors(self) -> tuple[str, ...]:
        """Distinct first corridors of the routes (the network's entry points), in route order."""
        return tuple(dict.fromkeys(r[0] for r in self.routes))

    def route_length_km(self, route: Sequence[str] | int) -> float:
        """Gate-centre polyline length (km): corridor lengths plus the gaps between the
        gate centres, first entry gate to last exit gate; at least
        :meth:`shortest_route_km`."""
        ids = self.routes[route] if isinstance(route, int) else tuple(route)
        cs = [self.corridor(i) for i in ids]
        total = sum(c.length_km for c in cs)
        total += sum(math.dist(a.exit_km, b.entry_km) for a, b in zip(cs, cs[1:]))
        return total

    def route_gates_km(self, route: Sequence[str] | int) -> tuple[Segment, ...]:
        """The route's gates in flight order (km): each corridor's entry gate, then its
        exit gate, each as (left end, right end) seen along the axis."""
        ids = self.routes[route] if isinstance(route, int) else tuple(route)
        gates: list[Segment] = []
        for c in (self.corridor(i) for i in ids):
            h = c.heading_rad
            lx, ly = -0.5 * c.width_km * math.sin(h), 0.5 * c.width_km * math.cos(h)
            for x, y in (c.entry_km, c.exit_km):
                gates.append(((x + lx, y + ly), (x - lx, y - ly)))
        return tuple(gates)

    def shortest_route_km(self, route: Sequence[str] | int) -> float:
        """Shortest distance (km) from the first entry gate to the last exit gate through
        every gate of the route in order (module docstring; :func:`shortest_path_km`)."""
        return shortest_path_km(self.route_gates_km(route))

    def final_goal_km(self, route: Sequence[str] | int) -> tuple[float, float]:
        """Final goal: ``goal_offset_km`` beyond the route's last exit gate, on its axis."""
        ids = self.routes[route] if isinstance(route, int) else tuple(route)
        c = self.corridor(ids[-1])
        h = c.heading_rad
        return (
            c.exit_km[0] + self.goal_offset_km * math.cos(h),
            c.exit_km[1] + self.goal_offset_km * math.sin(h),
        )


def route_path_km(network: Network, route: Sequence[str] | int) -> tuple[Point, ...]:
    """The polyline (km) a route's traffic flies: each corridor's entry and exit gate
    centres in flight order, then the final goal."""
    ids = network.routes[route] if isinstance(route, int) else tuple(route)
    points: list[Point] = []
    for c in (network.corridor(i) for i in ids):
        points += [c.entry_km, c.exit_km]
    return (*points, network.final_goal_km(ids))


class NetworkWarning(UserWarning):
    """A network that loads but will give degenerate traffic (see :func:`entry_conflicts`)."""


def _segments_to_many_km(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray
) -> np.ndarray:
    """Minimum distances (km) between segment a0-a1 ``(2,)`` and each segment b0-b1 ``(M,
    2)``: 0 where they cross, else the least of the four endpoint-to-segment distances (a
    segment with equal ends is a point)."""

    def point_seg(p: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        ax = q1 - q0
        n2 = (ax * ax).sum(-1)
        t = np.clip(((p - q0) * ax).sum(-1) / np.where(n2 > 0, n2, 1.0), 0.0, 1.0)
        t = np.where(n2 > 0, t, 0.0)
        return np.hypot(*(p - (q0 + t[..., None] * ax)).T)

    def cross(o: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (
            q[..., 0] - o[..., 0]
        )

    d1, d2 = cross(b0, b1, a0), cross(b0, b1, a1)
    d3, d4 = cross(a0, a1, b0), cross(a0, a1, b1)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    a0m, a1m = np.broadcast_to(a0, b0.shape), np.broadcast_to(a1, b0.shape)
    dist = np.minimum.reduce(
        [
            point_seg(a0m, b0, b1),
            point_seg(a1m, b0, b1),
            point_seg(b0, a0m, a1m),
            point_seg(b1, a0m, a1m),
        ]
    )
    return np.where(crossing, 0.0, dist)


def shortest_path_km(segments: Sequence[Segment]) -> float:
    """Length (km) of the shortest polyline that passes through a point of each segment of
    ``segments`` in order (km; a point is a segment with equal ends), its first and last
    points free on the first and last segment.

    A convex problem in one point per segment, ``x_k = a_k + t_k (b_k - a_k)`` with
    ``0 <= t_k <= 1``: minimize ``sum_k |x_{k+1} - x_k|``, solved as a second-order cone
    program (Clarabel, an interior-point solver). The value returned is the dual bound
    ``D(u) = sum_k min(c_k . a_k, c_k . b_k)``, ``c_k = u_{k-1} - u_k`` (``u_{-1}`` and
    ``u_{n-1}`` zero), of the solver's dual link directions ``u_k``, ``|u_k| <= 1``. For
    any feasible polyline ``sum_k |x_{k+1} - x_k| >= sum_k u_k . (x_{k+1} - x_k)
    = sum_k c_k . x_k >= D(u)`` (a linear function is least on a segment at an end), so
    the value is never above the minimum, whatever the solver's accuracy; it is below it
    by at most the duality gap (under 1e-9 km on the built-in networks). Results are
    cached.
    """
    key = tuple((tuple(map(float, p)), tuple(map(float, q))) for p, q in segments)
    return _shortest_path_km(key)


@functools.lru_cache(maxsize=4096)
def _shortest_path_km(segments: tuple[Segment, ...]) -> float:
    segs = np.array(segments, dtype=float).reshape(-1, 2, 2)
    n = len(segs)
    if n < 2:
        return 0.0
    a, e = segs[:, 0], segs[:, 1] - segs[:, 0]
    # variables z = [t_0 .. t_{n-1}, s_0 .. s_{n-2}]; constraints b - A z in the cones:
    # t_k >= 0 and 1 - t_k >= 0; (s_k, x_{k+1} - x_k) in the second-order cone
    k = np.arange(n)
    rows = [2 * k, 2 * k + 1]
    cols = [k, k]
    vals = [np.full(n, -1.0), np.ones(n)]
    rhs = np.zeros(2 * n + 3 * (n - 1))
    rhs[1 : 2 * n : 2] = 1.0
    link = np.arange(n - 1)
    r = 2 * n + 3 * link
    rows.append(r)
    cols.append(n + link)
    vals.append(np.full(n - 1, -1.0))
    for i in range(2):
        rows += [r + 1 + i, r + 1 + i]
        cols += [link + 1, link]
        vals += [-e[1:, i], e[:-1, i]]
        rhs[r + 1 + i] = a[1:, i] - a[:-1, i]
    nz = 2 * n - 1
    A = scipy.sparse.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(rhs), nz)
    )
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
    cones = [clarabel.NonnegativeConeT(2 * n)] + [clarabel.SecondOrderConeT(3)] * (n - 1)
    solution = clarabel.DefaultSolver(
        scipy.sparse.csc_matrix((nz, nz)),
        np.r_[np.zeros(n), np.ones(n - 1)],
        A,
        rhs,
        cones,
        settings,
    ).solve()
    # the dual of the cone (s_k, x_{k+1} - x_k) is (1, -u_k): u_k the link's direction
    u = -np.array(solution.z)[2 * n :].reshape(n - 1, 3)[:, 1:]
    u = u / np.maximum(1.0, np.hypot(u[:, 0], u[:, 1]))[:, None]
    zero = np.zeros((1, 2))
    c = np.vstack([zero, u]) - np.vstack([u, zero])
    return float(np.minimum((segs[:, 0] * c).sum(1), (segs[:, 1] * c).sum(1)).sum())


def entry_conflicts(
    network: Network, separation_km: float = SEPARATION_KM, approach_km: float = 1.0
) -> list[str]:
    """Entry corridors whose traffic would meet before it is in the network: pairs whose
    geometry coincides (same entry and exit gates), or whose approaches (the last
    ``approach_km`` before the entry gate, on the corridor axis, where aircraft spawn)
    come closer than ``separation_km``. Aircraft spawned at two such entries are in loss
    of separation from their first step; with queued spawn two of them can sit on one
    point for the whole episode. One message per pair.

    Also entries whose approach lies on another route's path (:func:`route_path_km`: its
    corridors and the gaps between them, to its final goal) closer than ``separation_km``
    (an entry corridor that another route flies through, or an approach across another
    route's corridors): aircraft released there meet the through traffic at their spawn
    point. The metered release holds a spawn while an aircraft is within twice the
    separation of the spawn point or predicted to come that close within
    ``EnvConfig.spawn_lookahead_s`` (default 10 s; 0: the distance check alone). One
    message per entry and route (none for a route whose entry was already reported with
    it); empty for a sound network."""
    out: list[str] = []
    entries = [network.corridor(c) for c in network.entry_corridors]
    gate = np.array([e.entry_km for e in entries])  # (E, 2) entry gate centres
    heading = np.array([e.heading_rad for e in entries])
    start = gate - approach_km * np.column_stack((np.cos(heading), np.sin(heading)))
    paired: set[tuple[str, str]] = set()  # entry pairs already reported
    for i, a in enumerate(entries):
        d = _segments_to_many_km(start[i], gate[i], start[i + 1 :], gate[i + 1 :])
        for b, db in zip(entries[i + 1 :], d.tolist()):
            if a.entry_km == b.entry_km and a.exit_km == b.exit_km:
                out.append(
                    f"{network.name}: entry corridors {a.id} and {b.id} coincide "
                    "(same entry and exit gates): their aircraft spawn on each other"
                )
            elif db < separation_km:
                out.append(
                    f"{network.name}: the approaches to entry corridors {a.id} and "
                    f"{b.id} come {db:.3f} km close (less than the {separation_km} km "
                    "separation): their aircraft spawn in conflict"
                )
            else:
                continue
            paired |= {(a.id, b.id), (b.id, a.id)}
    # every route's path as segments, each distinct segment once with the routes flying it
    paths = [route_path_km(network, r) for r in range(len(network.routes))]
    segs = np.array([(*p, *q) for path in paths for p, q in zip(path, path[1:])])
    owner = np.repeat(np.arange(len(paths)), [len(path) - 1 for path in paths])
    unique, which = np.unique(segs, axis=0, return_inverse=True)
    for i, e in enumerate(entries):
        d = _segments_to_many_km(start[i], gate[i], unique[:, :2], unique[:, 2:])[which]
        near = d < separation_km
        least: dict[int, float] = {}
        for r, dr in zip(owner[near].tolist(), d[near].tolist()):
            least[r] = min(dr, least.get(r, math.inf))
        for r in sorted(least):
            first = network.routes[r][0]
            if first == e.id or (e.id, first) in paired:
                continue
            out.append(
                f"{network.name}: the approach to entry corridor {e.id} lies "
                f"{least[r]:.3f} km from the path of route {network.route_names[r]} (less "
                f"than the {separation_km} km separation): its aircraft are released "
                "into that route's through traffic (the spawn look-ahead, "
                "--spawn-lookahead-s or EnvConfig.spawn_lookahead_s, holds them while "
                "it approaches; with 0 only the distance check does)"
            )
    return out


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    return float(value)


def _point(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(f"{where} must be a list [x, y] in km, got {value!r}")
    return (_number(value[0], f"{where}[0]"), _number(value[1], f"{where}[1]"))


def network_from_dict(data: Any, source: str = "<dict>") -> Network:
    """Build and validate a :class:`Network` from parsed YAML; errors name the field."""
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: a network file must be a mapping with keys name, corridors, routes"
        )
    if "generator" in data:  # a generated city network (layered_atm.city)
        from layered_atm.city import generated_network

        net = generated_network(data, source)
        for message in entry_conflicts(net):
            warnings.warn(message, NetworkWarning, stacklevel=2)
        return net
    allowed = {"name", "corridors", "routes", "goal_offset_km", "randomized", "description"}
    unknown = set(data) - allowed
    if unknown:
        raise ConfigError(
            f"{source}: unknown keys {sorted(unknown)}; allowed keys {sorted(allowed)}"
        )
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}: 'name' must be a non-empty string")
    raw_corridors = data.get("corridors")
    if not isinstance(raw_corridors, list) or not raw_corridors:
        raise ConfigError(f"{source}: 'corridors' must be a non-empty list")
    corridors: list[Corridor] = []
    seen: set[str] = set()
    for i, rc in enumerate(raw_corridors):
        where = f"{source}: corridors[{i}]"
        if not isinstance(rc, dict):
            raise ConfigError(f"{where} must be a mapping with keys id, entry, exit[, width_km]")
        extra = set(rc) - {"id", "entry", "exit", "width_km"}
        if extra:
            raise ConfigError(
                f"{where}: unknown keys {sorted(extra)}; allowed id, entry, exit, width_km"
            )
        if "id" not in rc or rc["id"] is None or str(rc["id"]) == "":
            raise ConfigError(f"{where}.id is missing")
        cid = str(rc["id"])
        if cid in seen:
            raise ConfigError(f"{where}.id {cid!r} is duplicated")
        seen.add(cid)
        for key in ("entry", "exit"):
            if key not in rc:
                raise ConfigError(f"{where}.{key} is missing")
        entry = _point(rc["entry"], f"{where}.entry")
        exit_ = _point(rc["exit"], f"{where}.exit")
        width = _number(rc.get("width_km", DEFAULT_WIDTH_KM), f"{where}.width_km")
        if width <= 0:
            raise ConfigError(f"{where}.width_km must be > 0, got {width}")
        if math.dist(entry, exit_) < 1e-6:
            raise ConfigError(f"{where}: entry and exit coincide (corridor length must be > 0)")
        corridors.append(Corridor(cid, entry, exit_, width))
    raw_routes = data.get("routes")
    if not isinstance(raw_routes, list) or not raw_routes:
        raise ConfigError(f"{source}: 'routes' must be a non-empty list of corridor id lists")
    routes: list[tuple[str, ...]] = []
    names: list[str] = []
    for i, rr in enumerate(raw_routes):
        where = f"{source}: routes[{i}]"
        rname = f"R{i + 1}"
        if isinstance(rr, dict):
            rname = str(rr.get("name", rname))
            rr = rr.get("corridors")
        if not isinstance(rr, list) or not rr:
            raise ConfigError(f"{where} must be a non-empty list of corridor ids")
        for j, cid in enumerate(rr):
            if str(cid) not in seen:
                raise ConfigError(
                    f"{where}[{j}]: unknown corridor {cid!r}; known ids {sorted(seen)}"
                )
        routes.append(tuple(str(c) for c in rr))
        names.append(rname)
    goal = _number(data.get("goal_offset_km", DEFAULT_GOAL_OFFSET_KM), f"{source}: goal_offset_km")
    if goal <= 0:
        raise ConfigError(f"{source}: goal_offset_km must be > 0, got {goal}")
    randomized = data.get("randomized", False)
    if not isinstance(randomized, bool):
        raise ConfigError(f"{source}: randomized must be true or false, got {randomized!r}")
    if randomized and (len(corridors) != 1 or len(routes) != 1):
        raise ConfigError(f"{source}: randomized networks must have exactly one corridor and route")
    net = Network(name, tuple(corridors), tuple(routes), tuple(names), goal, randomized)
    for message in entry_conflicts(net):
        warnings.warn(message, NetworkWarning, stacklevel=2)
    return net


def load_network(name_or_path: str | Path) -> Network:
    """Load a built-in network by name (``single``, ``merge``, ``double_merge``,
    ``split_merge``, ``combined``, ``city``) or any YAML file by path."""
    text: str
    source = str(name_or_path)
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_NETWORKS:
        text = resources.files("layered_atm.networks").joinpath(f"{name_or_path}.yaml").read_text()
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(
                f"network {source!r} is neither a built-in ({', '.join(BUILTIN_NETWORKS)}) "
                "nor an existing YAML file"
            )
        text = read_text(path, "network")
    return network_from_dict(load_yaml(text, source), source)
