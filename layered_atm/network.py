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

Spawn and metering are chosen per run (:class:`layered_atm.config.EnvConfig`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from layered_atm.input_files import load_yaml, read_text
from layered_atm.validation import ConfigError

DEFAULT_WIDTH_KM = 0.2
DEFAULT_GOAL_OFFSET_KM = 0.667
BUILTIN_NETWORKS = ("single", "merge", "double_merge", "split_merge", "combined")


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
        """Shortest route distance (km): corridor lengths plus the gaps between them,
        first entry gate to last exit gate (paper Table VI)."""
        ids = self.routes[route] if isinstance(route, int) else tuple(route)
        cs = [self.corridor(i) for i in ids]
        total = sum(c.length_km for c in cs)
        total += sum(math.dist(a.exit_km, b.entry_km) for a, b in zip(cs, cs[1:]))
        return total

    def final_goal_km(self, route: Sequence[str] | int) -> tuple[float, float]:
        """Final goal: ``goal_offset_km`` beyond the route's last exit gate, on its axis."""
        ids = self.routes[route] if isinstance(route, int) else tuple(route)
        c = self.corridor(ids[-1])
        h = c.heading_rad
        return (
            c.exit_km[0] + self.goal_offset_km * math.cos(h),
            c.exit_km[1] + self.goal_offset_km * math.sin(h),
        )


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
    return Network(name, tuple(corridors), tuple(routes), tuple(names), goal, randomized)


def load_network(name_or_path: str | Path) -> Network:
    """Load a built-in network by name (``single``, ``merge``, ``double_merge``,
    ``split_merge``, ``combined``) or any YAML file by path."""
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
