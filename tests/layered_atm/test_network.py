import math

import pytest
import yaml

from layered_atm.network import load_network
from layered_atm.validation import ConfigError


@pytest.mark.parametrize(
    "name, corridors, routes",
    [
        ("single", 1, 1),
        ("merge", 3, 2),
        ("double_merge", 5, 3),
        ("split_merge", 6, 2),
        ("combined", 18, 8),
    ],
)
def test_builtin_networks_load(name, corridors, routes):
    net = load_network(name)
    assert len(net.corridors) == corridors
    assert len(net.routes) == routes
    for c in net.corridors:
        assert c.length_km > 0 and c.width_km > 0


def test_combined_shortest_route_lengths_match_table_six():
    net = load_network("combined")
    table = {
        "R1": 13.8,
        "R2": 13.8,
        "R3": 10.3,
        "R4": 10.3,
        "R5": 10.7,
        "R6": 10.7,
        "R7": 10.7,
        "R8": 10.7,
    }
    for name, route in zip(net.route_names, net.routes):
        assert net.route_length_km(route) == pytest.approx(table[name], rel=0.03)
    assert net.entry_corridors == ("T0", "T4", "T6")


def test_route_length_is_corridors_plus_gaps():
    net = load_network("merge")
    t0, t2 = net.corridor("T0"), net.corridor("T2")
    expect = t0.length_km + t2.length_km + math.dist(t0.exit_km, t2.entry_km)
    assert net.route_length_km(("T0", "T2")) == pytest.approx(expect)


def _write(tmp_path, data):
    p = tmp_path / "net.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


GOOD = {
    "name": "mine",
    "corridors": [
        {"id": "A", "entry": [0, 0], "exit": [1, 0]},
        {"id": "B", "entry": [1.4, 0], "exit": [2.4, 0], "width_km": 0.3},
    ],
    "routes": [["A", "B"]],
}


def test_user_network_file_loads(tmp_path):
    net = load_network(_write(tmp_path, GOOD))
    assert net.name == "mine" and net.routes == (("A", "B"),)
    assert net.corridor("A").width_km == 0.2
    assert net.route_length_km(0) == pytest.approx(2.4)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["corridors"][0].pop("id"), r"corridors\[0\]\.id"),
        (lambda d: d["routes"].append(["A", "Z"]), r"routes\[1\]\[1\]: unknown corridor 'Z'"),
        (lambda d: d["corridors"][1].update(width_km=-0.1), r"corridors\[1\]\.width_km"),
        (
            lambda d: d["corridors"][0].update(entry=["x", 0]),
            r"corridors\[0\]\.entry\[0\] must be a number",
        ),
        (lambda d: d["corridors"][0].pop("exit"), r"corridors\[0\]\.exit is missing"),
        (lambda d: d.pop("routes"), "routes"),
        (lambda d: d.update(colour="red"), "unknown keys"),
    ],
)
def test_bad_network_files_name_the_field(tmp_path, mutate, message):
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    mutate(data)
    with pytest.raises(ConfigError, match=message):
        load_network(_write(tmp_path, data))


def test_unknown_network_name():
    with pytest.raises(ConfigError, match="built-in"):
        load_network("no_such_network")
