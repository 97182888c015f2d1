import math
import warnings
from pathlib import Path

import pytest
import yaml

from layered_atm.network import (
    NetworkWarning,
    entry_conflicts,
    load_network,
    network_from_dict,
    route_path_km,
)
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


def test_combined_gate_centre_route_lengths_match_table_six():
    # the paper's "shortest distance" column is the gate-centre polyline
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


def _reference_shortest_km(gates) -> tuple[float, float]:
    """Independent check: (optimal value, length of the solver's feasible path) by cvxpy."""
    import cvxpy as cp
    import numpy as np

    g = np.array(gates, dtype=float)
    t = cp.Variable(len(g))
    pts = [g[k, 0] + t[k] * (g[k, 1] - g[k, 0]) for k in range(len(g))]
    prob = cp.Problem(
        cp.Minimize(sum(cp.norm(pts[k + 1] - pts[k]) for k in range(len(g) - 1))), [t >= 0, t <= 1]
    )
    prob.solve(solver=cp.CLARABEL)
    x = g[:, 0] + np.clip(t.value, 0, 1)[:, None] * (g[:, 1] - g[:, 0])
    return prob.value, float(np.hypot(*np.diff(x, axis=0).T).sum())


@pytest.mark.parametrize("name", ["merge", "double_merge", "split_merge", "combined"])
def test_shortest_route_is_the_minimum_through_the_gates(name):
    net = load_network(name)
    for k in range(len(net.routes)):
        value, feasible = _reference_shortest_km(net.route_gates_km(k))
        shortest = net.shortest_route_km(k)
        assert shortest <= feasible + 1e-12  # never above a path through the gates
        assert shortest == pytest.approx(value, abs=1e-7)
        assert shortest < net.route_length_km(k)  # the turns are cut inside the corridors


def test_shortest_route_of_a_straight_corridor_is_its_length():
    net = load_network("single")
    assert net.shortest_route_km(0) == pytest.approx(net.route_length_km(0), abs=1e-9)
    tilted = network_from_dict(
        {
            "name": "tilted",
            "corridors": [{"id": "A", "entry": [0.3, -0.2], "exit": [1.1, 1.4], "width_km": 0.3}],
            "routes": [["A"]],
        }
    )
    assert tilted.shortest_route_km(0) == pytest.approx(tilted.corridor("A").length_km, abs=1e-9)


def test_route_gates_are_perpendicular_to_the_axis_with_the_corridor_width():
    net = load_network("merge")
    c = net.corridor("T0")
    (l0, r0), (l1, r1) = net.route_gates_km(0)[:2]
    assert math.dist(l0, r0) == pytest.approx(c.width_km)
    assert math.dist(l1, r1) == pytest.approx(c.width_km)
    assert ((l0[0] + r0[0]) / 2, (l0[1] + r0[1]) / 2) == pytest.approx(c.entry_km)
    axis = (math.cos(c.heading_rad), math.sin(c.heading_rad))
    assert (r0[0] - l0[0]) * axis[0] + (r0[1] - l0[1]) * axis[1] == pytest.approx(0.0)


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


@pytest.mark.parametrize("name", ["single", "merge", "double_merge", "split_merge", "combined"])
def test_shipped_networks_have_no_entry_conflicts(name):
    assert entry_conflicts(load_network(name)) == []


def _through_traffic(b_entry, extra_routes=()):
    return network_from_dict(
        {
            "name": "through",
            "corridors": [
                {"id": "A", "entry": [0.0, 0.0], "exit": [1.0, 0.0]},
                {"id": "B", "entry": list(b_entry), "exit": [6.0, 1.0]},
                {"id": "X", "entry": [3.0, -2.0], "exit": [3.0, 2.0]},
            ],
            "routes": [["A", "B"], ["B"], *extra_routes],
        }
    )


def test_an_entry_that_another_route_flies_through_warns():
    with pytest.warns(
        NetworkWarning, match="entry corridor B lies 0.000 km from the path of route R1"
    ):
        net = _through_traffic((4.0, 1.0))
    assert route_path_km(net, 0) == (
        (0.0, 0.0),
        (1.0, 0.0),
        (4.0, 1.0),
        (6.0, 1.0),
        net.final_goal_km(0),
    )


def test_an_approach_across_another_routes_corridor_warns():
    # X (x = 3, y from -2 to 2) crosses the approach to B (the last km before B's entry
    # gate: x from 3 to 4 at y = 1); X's own approach (y from -3 to -2) is clear of both
    # other paths
    with pytest.warns(NetworkWarning) as record:
        _through_traffic((4.0, 1.0), extra_routes=(["X"],))
    messages = sorted(str(w.message) for w in record)
    assert len(messages) == 2
    assert "entry corridor B" in messages[0] and "route R1" in messages[0]
    assert "entry corridor B" in messages[1] and "route R3" in messages[1]


def test_an_approach_clear_of_every_other_path_does_not_warn():
    net = network_from_dict(
        {
            "name": "apart",
            "corridors": [
                {"id": "A", "entry": [0.0, 0.0], "exit": [2.0, 0.0]},
                {"id": "B", "entry": [0.0, 1.0], "exit": [2.0, 1.0]},
            ],
            "routes": [["A"], ["B"]],
        }
    )
    assert entry_conflicts(net) == []
    # the same approaches 0.1 km apart (less than the 0.15 km separation) do warn
    assert entry_conflicts(net, separation_km=1.1)


EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples" / "networks").glob("*.yaml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_networks_load_and_only_the_feeder_warns(path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        net = load_network(path)
    assert net.name == path.stem
    messages = [str(w.message) for w in caught if issubclass(w.category, NetworkWarning)]
    if path.stem == "feeder":
        assert len(messages) == 1 and "entry corridor B" in messages[0]
    else:
        assert messages == []


def test_the_examples_folder_is_found():
    assert len(EXAMPLES) >= 6


def _point_segment_km(p, a, b) -> float:
    ax, ay = b[0] - a[0], b[1] - a[1]
    n2 = ax * ax + ay * ay
    t = 0.0 if n2 == 0 else min(1.0, max(0.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / n2))
    return math.dist(p, (a[0] + t * ax, a[1] + t * ay))


def _segments_km(a0, a1, b0, b1) -> float:
    """Reference: the minimum distance between two segments, one pair at a time."""

    def cross(o, p, q) -> float:
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    if cross(b0, b1, a0) * cross(b0, b1, a1) < 0 and cross(a0, a1, b0) * cross(a0, a1, b1) < 0:
        return 0.0
    return min(
        _point_segment_km(a0, b0, b1),
        _point_segment_km(a1, b0, b1),
        _point_segment_km(b0, a0, a1),
        _point_segment_km(b1, a0, a1),
    )


def test_the_batched_segment_distance_equals_a_pairwise_reference():
    import numpy as np

    from layered_atm.network import _segments_to_many_km

    rng = np.random.default_rng(0)
    b = rng.uniform(-2.0, 2.0, (400, 4))
    b[:20, 2:] = b[:20, :2]  # points
    b[20:40] = np.array([0.0, 0.0, 1.0, 1.0]) + rng.uniform(-1, 1, (20, 1)) * [
        1,
        1,
        1,
        1,
    ]  # collinear
    assert (
        _segments_to_many_km(
            np.zeros(2), np.array([1.0, 0.0]), np.array([[0.5, -1.0]]), np.array([[0.5, 1.0]])
        )[0]
        == 0.0
    )
    for _ in range(20):
        a = rng.uniform(-2.0, 2.0, 4)
        fast = _segments_to_many_km(a[:2], a[2:], b[:, :2], b[:, 2:])
        ref = [_segments_km(tuple(a[:2]), tuple(a[2:]), tuple(x[:2]), tuple(x[2:])) for x in b]
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)
