"""Flow metrics on hand-built trajectories with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from layered_atm import flow_metrics as fm
from layered_atm.metrics import EpisodeRecord, throughput_per_min
from layered_atm.network import network_from_dict
from layered_atm.units import KT_TO_MPS, MPS_TO_KT

PRE, IN, POST = 1, 2, 3


def straight_net(length_km: float = 2.0, goal_km: float = 0.6):
    return network_from_dict(
        {
            "name": "line",
            "goal_offset_km": goal_km,
            "corridors": [{"id": "A", "entry": [0.0, 0.0], "exit": [length_km, 0.0]}],
            "routes": [["A"]],
        }
    )


def two_leg_net():
    # A: (0,0)->(1,0), gap 0.5 km, B: (1.5,0)->(3.5,0); shortest = 1 + 0.5 + 2 = 3.5 km
    return network_from_dict(
        {
            "name": "two",
            "goal_offset_km": 0.5,
            "corridors": [
                {"id": "A", "entry": [0.0, 0.0], "exit": [1.0, 0.0]},
                {"id": "B", "entry": [1.5, 0.0], "exit": [3.5, 0.0]},
            ],
            "routes": [["A", "B"]],
        }
    )


def make_record(
    pos,
    active,
    spawn_pos,
    spawn_step,
    finish_step,
    phase=None,
    leg=None,
    route_id=None,
    v_max=90.0,
    dt=1.0,
):
    pos = np.asarray(pos, float)
    T, N = pos.shape[:2]
    z = np.zeros((T, N), bool)
    return EpisodeRecord(
        dt_s=dt,
        pos=pos,
        speed=np.zeros((T, N)),
        active=np.asarray(active, bool),
        phase=np.ones((T, N), np.int8) if phase is None else np.asarray(phase, np.int8),
        inside=z,
        leg=np.zeros((T, N), np.int64) if leg is None else np.asarray(leg),
        los_sampled=z,
        los_exact=z,
        min_dist_exact_m=np.full((T, N), np.inf),
        spawn_step=np.asarray(spawn_step),
        finish_step=np.asarray(finish_step),
        route_id=np.zeros(N, np.int64) if route_id is None else np.asarray(route_id),
        v_max_mps=np.full(N, v_max),
        route_length_m=np.full(N, np.nan),
        spawn_pos=np.asarray(spawn_pos, float),
    )


def head_on(gap_steps: list[float]):
    """Two aircraft on the x axis; per step the given separation (m)."""
    T = len(gap_steps)
    pos = np.zeros((T, 2, 2))
    pos[:, 0, 0] = -np.asarray(gap_steps) / 2
    pos[:, 1, 0] = np.asarray(gap_steps) / 2
    return make_record(pos, np.ones((T, 2)), pos[0], [0, 0], [-1, -1])


def test_nmac_between_steps_is_counted():
    # the two aircraft pass through each other between samples: sampled distance is
    # always 400 m, exact minimum within step 1 is 0
    T = 3
    pos = np.zeros((T, 2, 2))
    pos[:, 0, 0] = [-200.0, 200.0, 600.0]
    pos[:, 1, 0] = [200.0, -200.0, -600.0]
    rec = make_record(pos, np.ones((T, 2)), [[-600.0, 0.0], [600.0, 0.0]], [0, 0], [-1, -1])
    assert fm.nmac_count(rec, nmac_km=0.1) == 1
    assert fm.nmac_count(rec, nmac_km=0.0001) == 1  # exact pass through 0


def test_nmac_counts_encounters_not_steps():
    # far, close for 3 steps, far, close again: two encounters
    rec = head_on([500, 500, 50, 40, 50, 500, 500, 60, 500])
    # segments between samples move linearly, so only the close samples' steps count
    assert fm.nmac_count(rec, nmac_km=0.1) == 2
    assert fm.nmac_count(rec, nmac_km=0.045) == 1
    assert fm.nmac_count(rec, nmac_km=0.01) == 0


def test_nmac_ignores_inactive_aircraft():
    rec = head_on([500, 50, 50, 500])
    rec.active[:, 1] = False
    assert fm.nmac_count(rec) == 0


def test_free_flow_time_constant_speed_and_with_acceleration():
    net = straight_net(2.0, goal_km=0.6)
    spawn = np.array([[-1000.0, 0.0]])
    rec = make_record(np.zeros((1, 1, 2)), np.ones((1, 1)), spawn, [0], [-1], v_max=100.0)
    # path = 1 km approach + 2 km corridor + (0.6 - 0.35) km to the goal circle = 3250 m
    assert fm.free_flow_path_m(net, rec.route_id, spawn, 0.35)[0] == pytest.approx(3250.0)
    t = fm.free_flow_time_s(net, rec, 0.35)
    assert t[0] == pytest.approx(32.5)
    # from 50 m/s at 2 m/s^2: 25 s and 1875 m to reach 100 m/s, then 1375 m at 100 m/s
    t = fm.free_flow_time_s(net, rec, 0.35, spawn_speed_mps=50.0, a_max_mps2=2.0)
    assert t[0] == pytest.approx(25.0 + 13.75)
    # short distance: never reaches v_max: 50 t + t^2 = 1000 -> t = -25 + sqrt(1625)
    short = fm._time_to_cover(np.array([1000.0]), 50.0, 100.0, 2.0)
    assert short[0] == pytest.approx(-25.0 + np.sqrt(1625.0))
    # the upper bound at 175 kt for every aircraft
    t175 = fm.free_flow_time_s(net, rec, 0.35, v_max_mps=175 * KT_TO_MPS)
    assert t175[0] == pytest.approx(3250.0 / (175 * KT_TO_MPS))


def test_travel_time_and_exit_times():
    rec = make_record(
        np.zeros((5, 3, 2)), np.ones((5, 3)), np.zeros((3, 2)), [0, 2, 1], [4, 5, -1], dt=2.0
    )
    tt = fm.travel_time_s(rec)
    assert tt[0] == 8.0 and tt[1] == 6.0 and np.isnan(tt[2])
    np.testing.assert_allclose(fm.exit_times_s(rec), [8.0, 10.0])
    ref = fm.reference_exit_times_s(rec, np.array([3.0, 3.0, 3.0]))
    np.testing.assert_allclose(ref, [3.0, 7.0, 5.0])


def test_throughput_sliding_window():
    exits = np.array([10.0, 20.0, 30.0, 100.0])
    t = np.array([0.0, 30.0, 60.0, 89.9, 90.0, 100.0, 200.0])
    np.testing.assert_allclose(throughput_per_min(exits, t, 60.0), [0, 3, 3, 1, 0, 1, 0])
    # 30 s window scales to per minute
    np.testing.assert_allclose(throughput_per_min(exits, np.array([30.0]), 30.0), [6.0])


def _fly_straight(x0: float, v: float, steps: int, net, dt: float = 1.0):
    """One aircraft flying along +x from x0 at v; phases and legs from the geometry."""
    xs = x0 + v * dt * np.arange(1, steps + 1)
    pos = np.zeros((steps, 1, 2))
    pos[:, 0, 0] = xs
    cs = net.corridors
    leg = np.zeros(steps, np.int64)
    phase = np.zeros(steps, np.int8)
    k = 0
    for i, x in enumerate(xs):
        c = cs[k]
        if x > c.exit_km[0] * 1000 and k < len(cs) - 1:
            k += 1
            c = cs[k]
        leg[i] = k
        s = x - c.entry_km[0] * 1000
        phase[i] = PRE if s < 0 else (IN if s <= c.length_km * 1000 else POST)
    return make_record(
        pos,
        np.ones((steps, 1)),
        [[x0, 0.0]],
        [0],
        [steps],
        phase=phase[:, None],
        leg=leg[:, None],
        v_max=v,
        dt=dt,
    )


def test_route_stretch_interpolates_gate_crossings():
    net = two_leg_net()
    # from x = -1030 m at 70 m/s: gates at 0 and 3500 m fall inside steps
    rec = _fly_straight(-1030.0, 70.0, 80, net)
    st = fm.route_stretch(net, rec)
    assert st["distance_m"][0] == pytest.approx(3500.0)
    assert st["time_s"][0] == pytest.approx(50.0)
    rows = fm.route_statistics(net, rec)
    assert len(rows) == 1
    r = rows[0]
    assert r["shortest_km"] == pytest.approx(3.5)  # straight: the gate-centre line
    assert r["centerline_km"] == pytest.approx(3.5)
    assert r["actual_km"] == pytest.approx(3.5)
    assert r["speed_kt"] == pytest.approx(70.0 * MPS_TO_KT)
    assert r["aircraft"] == 1 and r["finished"] == 1 and r["through_gates"] == 1


def test_route_stretch_detour_is_longer():
    net = straight_net(2.0)
    # zig-zag inside the corridor: 45 deg legs make the flown distance sqrt(2) x 2 km
    xs = np.arange(-100.0, 2200.0, 50.0)
    ys = np.where((np.arange(xs.size) % 2) == 0, 0.0, 50.0)
    T = xs.size - 1
    pos = np.stack([xs[1:], ys[1:]], -1)[:, None, :]
    s = xs[1:]
    phase = np.where(s < 0, PRE, np.where(s <= 2000.0, IN, POST))[:, None]
    rec = make_record(pos, np.ones((T, 1)), [[xs[0], ys[0]]], [0], [T], phase=phase)
    st = fm.route_stretch(net, rec)
    assert st["distance_m"][0] == pytest.approx(2000.0 * np.sqrt(2.0), rel=1e-9)


def test_flow_metrics_keys_and_unfinished():
    net = straight_net(2.0)
    rec = _fly_straight(-1000.0, 90.0, 10, net)
    rec.finish_step[:] = -1
    out = fm.flow_metrics(net, rec)
    assert out["nmac_count"] == 0.0
    assert np.isnan(out["travel_time_s"]) and np.isnan(out["travel_time_ratio"])
    assert out["throughput_peak_per_min"] == 0.0
    assert out["throughput_reference_peak_per_min"] == 1.0
    assert out["throughput_bound_peak_per_min"] == 1.0  # it could have exited


def test_corridor_conformance_puts_the_time_outside_on_the_corridor_it_was_lost_in():
    net = two_leg_net()
    rec = _fly_straight(-200.0, 50.0, 90, net)
    in_a = (rec.phase[:, 0] == IN) & (rec.leg[:, 0] == 0)
    in_b = (rec.phase[:, 0] == IN) & (rec.leg[:, 0] == 1)
    rec.inside[:, 0] = rec.phase[:, 0] == IN
    rec.inside[np.flatnonzero(in_b)[:8], 0] = False  # 8 s outside B's walls after its gate
    rows = {r["corridor"]: r for r in fm.corridor_conformance(net, rec)}
    assert list(rows) == ["A", "B"]
    assert rows["A"]["in_corridor_s"] == in_a.sum() == 21  # 0-1000 m in steps of 50 m
    assert rows["A"]["outside_pct"] == 0.0
    assert rows["B"]["in_corridor_s"] == in_b.sum() == 41  # 1500-3500 m
    assert rows["B"]["outside_pct"] == pytest.approx(100.0 * 8 / 41)
    assert rows["A"]["aircraft"] == rows["B"]["aircraft"] == 1
    rec.active[:] = False
    assert all(
        np.isnan(r["outside_pct"]) and r["aircraft"] == 0 for r in fm.corridor_conformance(net, rec)
    )


def test_route_table_shortest_distance_cuts_inside_the_corridors():
    # A: (0,0)->(1,0), B: (1.5,0.3)->(2.5,0.3), width 0.2: the shortest path runs along A's
    # upper wall (y = 0.1) and B's lower wall (y = 0.2)
    net = network_from_dict(
        {
            "name": "offset",
            "corridors": [
                {"id": "A", "entry": [0.0, 0.0], "exit": [1.0, 0.0]},
                {"id": "B", "entry": [1.5, 0.3], "exit": [2.5, 0.3]},
            ],
            "routes": [["A", "B"]],
        }
    )
    rows = fm.route_statistics(net, _fly_straight(-200.0, 50.0, 5, net))
    assert rows[0]["shortest_km"] == pytest.approx(2.0 + np.hypot(0.5, 0.1), abs=1e-9)
    assert rows[0]["centerline_km"] == pytest.approx(2.0 + np.hypot(0.5, 0.3))


def _rule_episodes():
    from controllers.rule_based import RuleBasedController
    from layered_atm.config import DynamicsConfig, EnvConfig
    from layered_atm.network import load_network
    from layered_atm.rollout import run_episode
    from layered_atm.stack import Stack

    for profile, name, n in [
        ("paper", "merge", 12),
        ("authors_code", "double_merge", 12),
        ("paper", "split_merge", 10),
        ("authors_code", "combined", 16),
    ]:
        net = load_network(name)
        cfg = EnvConfig(dynamics=DynamicsConfig.from_profile(profile), episode_s=400.0)
        rec, _ = run_episode(net, Stack(RuleBasedController(cfg.dynamics)), n, cfg, seed=3)
        yield net, cfg, rec


@pytest.fixture(scope="module")
def rule_episodes():
    return list(_rule_episodes())


def test_no_aircraft_beats_the_shortest_distance(rule_episodes):
    for net, _, rec in rule_episodes:
        st = fm.route_stretch(net, rec)
        flew = np.isfinite(st["distance_m"])
        assert flew.sum() >= rec.pos.shape[1] - 1
        shortest = np.array([net.shortest_route_km(int(r)) for r in rec.route_id])
        centre = np.array([net.route_length_km(int(r)) for r in rec.route_id])
        actual = st["distance_m"][flew] / 1000.0
        assert (actual >= shortest[flew] - 1e-6).all(), net.name
        assert (shortest <= centre + 1e-12).all()
        assert fm.passes_gates(net, rec)[flew].all()


def test_throughput_bound_holds_on_episodes(rule_episodes):
    for net, cfg, rec in rule_episodes:
        e = fm.earliest_exit_times_s(net, rec, cfg.goal_threshold_km, cfg.dynamics.a_max_mps2)
        fin = rec.finish_step >= 0
        assert fin.any() and np.isfinite(e[rec.spawn_step >= 0]).all()
        assert (rec.finish_step[fin] * rec.dt_s >= e[fin]).all(), net.name
        c = fm.throughput_bound_curves(rec, e)
        assert (c["exits"] <= c["exits_bound"]).all()
        assert (c["per_min"] <= c["per_min_bound"]).all()
        assert c["exits"][-1] == fin.sum() and c["exits_bound"][-1] == rec.pos.shape[1]
        out = fm.flow_metrics(
            net, rec, goal_threshold_km=cfg.goal_threshold_km, a_max_mps2=cfg.dynamics.a_max_mps2
        )
        assert out["throughput_bound_peak_per_min"] >= out["throughput_peak_per_min"]


def test_throughput_bound_for_an_aircraft_that_cuts_outside_the_gates():
    # an L-shaped route flown straight from the spawn point to the goal, outside the
    # corridors: the bound falls back to the straight distance to the goal circle
    net = network_from_dict(
        {
            "name": "ell",
            "goal_offset_km": 0.6,
            "corridors": [
                {"id": "A", "entry": [0.0, 0.0], "exit": [1.0, 0.0]},
                {"id": "B", "entry": [1.5, 0.5], "exit": [1.5, 1.5]},
            ],
            "routes": [["A", "B"]],
        }
    )
    goal = np.array(net.final_goal_km(0)) * 1000.0
    spawn = np.array([-500.0, 0.0])
    v, dt = 80.0, 1.0
    d = goal - spawn
    steps = int(np.ceil((np.hypot(*d) - 350.0) / (v * dt)))
    pos = spawn + d / np.hypot(*d) * v * dt * np.arange(1, steps + 1)[:, None]
    rec = make_record(pos[:, None], np.ones((steps, 1)), spawn[None], [0], [steps], v_max=v)
    assert not fm.passes_gates(net, rec)[0]
    e = fm.earliest_exit_times_s(net, rec, 0.35)
    assert e[0] == pytest.approx((np.hypot(*d) - 350.0 - fm.ROUNDING_ALLOWANCE_M) / v)
    assert rec.finish_step[0] * dt >= e[0]
    # flown through the gates it is held to the free-flow path
    on_axis = _fly_straight(-1000.0, 70.0, 60, straight_net(2.0))
    assert fm.passes_gates(straight_net(2.0), on_axis)[0]
