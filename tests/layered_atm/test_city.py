"""Generated city networks: geometry, validation, YAML form and the shipped example."""

from __future__ import annotations

import math

import numpy as np
import pytest

from layered_atm.city import CityConfig, city_network
from layered_atm.config import EnvConfig
from layered_atm.network import entry_conflicts, load_network
from layered_atm.sim import BatchedCorridorSim
from layered_atm.validation import ConfigError


def junctions(net):
    """Per consecutive pair of corridors of every route: gap (km) and turn (degrees)."""
    out = []
    for r in net.routes:
        for a, b in zip(r, r[1:]):
            ca, cb = net.corridor(a), net.corridor(b)
            turn = math.degrees(math.remainder(cb.heading_rad - ca.heading_rad, 2 * math.pi))
            out.append((math.dist(ca.exit_km, cb.entry_km), abs(turn)))
    return np.array(out)


@pytest.mark.parametrize(
    "cfg",
    [
        CityConfig(),
        CityConfig(rows=2, cols=3, lanes=3),
        CityConfig(lanes=1, turns=False),
        CityConfig(kind="radial"),
        CityConfig(kind="radial", spokes=5, lanes=2),
    ],
)
def test_generated_networks_are_sound(cfg):
    net = city_network(cfg)
    assert len(net.corridors) == cfg.corridor_count()
    assert entry_conflicts(net) == []
    j = junctions(net)
    assert (j[:, 0] >= cfg.gap_km - 1e-9).all()  # every junction has its gap
    assert (j[:, 1] <= 90.0 + 1e-9).all()
    used = {c for r in net.routes for c in r}
    assert used == {c.id for c in net.corridors}  # no corridor left unflown
    # merges and splits: corridors with several predecessors / successors
    succ: dict[str, set] = {}
    pred: dict[str, set] = {}
    for r in net.routes:
        for a, b in zip(r, r[1:]):
            succ.setdefault(a, set()).add(b)
            pred.setdefault(b, set()).add(a)
    if cfg.kind == "radial" or cfg.turns:
        assert max(map(len, succ.values())) > 1
        assert max(map(len, pred.values())) > 1


def test_lattice_counts():
    cfg = CityConfig(rows=3, cols=2, lanes=4)
    net = city_network(cfg)
    assert len(net.entry_corridors) == 4 * (3 + 2)
    assert len(net.routes) == 4 * 3 * (1 + 2) + 4 * 2 * (1 + 3)


@pytest.mark.parametrize(
    "data,match",
    [
        ({"lanes": 0}, "generator.lanes=0 must be >= 1"),
        ({"kind": "grid"}, "generator.kind"),
        ({"lanez": 2}, "lanez"),
        ({"block_km": 1.0}, "generator.block_km"),
        ({"width_km": 0.5}, "generator.width_km"),
        ({"kind": "radial", "hub_km": 0.1, "spokes": 40}, "generator.hub_km"),
        ({"rows": 200, "cols": 200, "lanes": 2}, "corridors exceed"),
    ],
)
def test_bad_generator_settings_name_the_field(data, match):
    with pytest.raises(ConfigError, match=match):
        CityConfig.from_dict(data)


def test_network_files_with_a_generator(tmp_path):
    path = tmp_path / "town.yaml"
    path.write_text("name: town\ngenerator: {kind: radial, spokes: 4, lanes: 2}\n")
    net = load_network(path)
    assert net.name == "town"
    assert net == city_network(CityConfig(kind="radial", spokes=4, lanes=2), "town")
    path.write_text("name: town\ngenerator: {kind: radial, lanes: -1}\n")
    with pytest.raises(ConfigError, match="town.yaml: generator.lanes"):
        load_network(path)
    path.write_text("name: town\ngenerator: {}\ncorridors: []\n")
    with pytest.raises(ConfigError, match="unknown keys"):
        load_network(path)


def test_the_shipped_city_holds_ten_thousand_aircraft():
    net = load_network("city")
    assert len(net.corridors) == 2496 and len(net.entry_corridors) == 192
    sim = BatchedCorridorSim(net, 10_000, 1, EnvConfig(spawn="queue"), seed=0, autoreset=False)
    assert sim.active.sum() == 10_000
    res = sim.step(np.zeros((1, 10_000, 2)))
    # queued aircraft start separated: nobody closer than the separation
    assert (res.info["min_dist_exact_m"][res.info["active"]] >= 150.0).all()
