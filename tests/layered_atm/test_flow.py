"""The flow layer (layered_atm.flow): configs, the adaptive rule, the scheduler, entry delay."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm.config import EnvConfig
from layered_atm.flow import (
    AdmissionZones,
    FlowConfig,
    adaptive_hold,
    entry_delay_s,
    merge_convergence_rad,
    merge_corridors,
    merge_positions,
    merge_spacing_m,
    route_gate_distances_m,
    scheduled_releases,
)
from layered_atm.flow_metrics import flow_metrics, travel_time_s
from layered_atm.network import load_network
from layered_atm.rollout import run_episode
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import Stack
from layered_atm.units import KM_TO_M, KT_TO_MPS
from layered_atm.validation import ConfigError


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"mode": "greedy"}, "flow.mode"),
        ({"lookahead_merges": 0}, "flow.lookahead_merges"),
        ({"merge_spacing_km": 0.0}, "flow.merge_spacing_km"),
        ({"merge_gap_km": -1.0}, "flow.merge_gap_km"),
        ({"downstream_km": 0.0}, "flow.downstream_km"),
        ({"speed_floor_kt": -5.0}, "flow.speed_floor_kt"),
        ({"trail_gap_km": float("nan")}, "flow.trail_gap_km"),
        ({"planned_speed_kt": float("nan")}, "flow.planned_speed_kt"),
        ({"slot_spacing_km": -0.1}, "flow.slot_spacing_km"),
        ({"merge_angle_free_deg": 0.0}, "flow.merge_angle_free_deg"),
        ({"merge_angle_free_deg": 200.0}, "flow.merge_angle_free_deg"),
        ({"merge_angle_free_deg": "wide"}, "flow.merge_angle_free_deg"),
    ],
)
def test_bad_flow_config_names_the_field(kw, field):
    with pytest.raises(ConfigError, match=field):
        EnvConfig(flow=FlowConfig(**kw)).validate()


def test_flow_config_round_trips_and_needs_metered_spawn():
    cfg = EnvConfig(flow=FlowConfig(mode="adaptive", merge_gap_km=0.7))
    assert EnvConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="flow.mode='scheduled' needs spawn='metered'"):
        EnvConfig(spawn="queue", flow=FlowConfig(mode="scheduled")).validate()


def test_merges_of_the_paper_networks():
    def names(net_name):
        net = load_network(net_name)
        return [net.corridors[c].id for c in merge_corridors(net)]

    assert names("merge") == ["T2"]
    assert names("double_merge") == ["T2", "T4"]
    assert names("split_merge") == ["T5"]
    assert names("combined") == ["T5", "T11", "T12"]


def test_merge_convergence_is_the_widest_angle_between_feeder_corridors():
    def degrees(net_name):
        net = load_network(net_name)
        return {net.corridors[m].id: np.degrees(a) for m, a in merge_convergence_rad(net).items()}

    assert degrees("merge") == pytest.approx({"T2": 90.0})
    assert degrees("double_merge") == pytest.approx({"T2": 72.0, "T4": 60.0}, abs=0.05)
    # combined's T12 is fed from T5 and T11 (77 and 7 deg turns onto it, the same side)
    assert degrees("combined") == pytest.approx({"T5": 89.2, "T11": 51.4, "T12": 69.8}, abs=0.05)


def test_merge_spacing_widens_only_where_streams_converge_wider_than_the_free_angle():
    net = load_network("double_merge")  # merges converging at 72 (T2) and 60 deg (T4)
    t2, t4 = net.corridor_index("T2"), net.corridor_index("T4")
    plain = merge_spacing_m(net, FlowConfig(merge_spacing_km=0.1))  # free angle 180: never
    assert np.all(plain == 100.0)
    just_free = FlowConfig(merge_spacing_km=0.1, merge_angle_free_deg=72.5)
    assert np.all(merge_spacing_m(net, just_free) == 100.0)
    wide = merge_spacing_m(net, FlowConfig(merge_spacing_km=0.1, merge_angle_free_deg=40.0))
    phi = merge_convergence_rad(net)
    for m in (t2, t4):
        assert wide[m] == pytest.approx(
            100.0 * (np.cos(np.radians(20.0)) / np.cos(phi[m] / 2)) ** 3
        )
    assert wide[t2] > wide[t4] > 100.0
    others = np.ones(len(net.corridors), dtype=bool)
    others[[t2, t4]] = False
    assert np.all(wide[others] == 100.0)


@pytest.mark.parametrize("name", ["merge", "double_merge", "split_merge", "combined"])
def test_the_learned_admission_keeps_the_plain_spacing_on_every_paper_network(name):
    """Every merge of the paper networks converges at 90 deg or less, so the learned
    stack's admission (free angle 90) widens none of them, to the last bit."""
    net = load_network(name)
    learned = FlowConfig.adaptive_for("marl")
    assert learned.merge_angle_free_deg == 90.0
    assert np.all(merge_spacing_m(net, learned) == learned.merge_spacing_km * KM_TO_M)
    assert max(merge_convergence_rad(net).values()) <= np.pi / 2


def test_adaptive_flux_holds_at_a_merge_whose_spacing_the_convergence_widened():
    """On ``merge`` (streams converging at 90 deg) a free angle of 1 deg widens the
    spacing by (cos(0.5 deg) / cos(45 deg))^3 = 2.83: a reserve 5 % above what the plain
    spacing needs for the release (at either rank) then holds it."""
    net, plain, d_m = _merge_zones()
    _, widened, _ = _merge_zones(merge_angle_free_deg=1.0)
    m = net.corridor_index("T2")
    assert widened.spacing_m[m] == pytest.approx(
        plain.spacing_m[m] * (np.cos(np.radians(0.5)) / np.sqrt(0.5)) ** 3
    )
    v_a = 40.0
    planes = [(1, f * d_m, v_a) for f in (0.2, 0.4, 0.6)]
    v_down = plain.floor_mps + 1.05 * 5 * v_a / d_m * plain.spacing_m[m]
    for n_far in (0, 1):  # either rank of entry point 0
        state = _merge_net_state(net, plain, planes, v_down=v_down, n_far=n_far)
        assert not adaptive_hold(plain, *state)[0, 0]
        assert adaptive_hold(widened, *state)[0, 0]


def test_fixed_releases_at_the_demand_times():
    net = load_network("combined")
    sim = BatchedCorridorSim(net, 12, 2, EnvConfig(), seed=3)
    assert np.array_equal(sim.release_time, sim.spawn_time)
    assert sim.flow_zones is None and "release_time" in sim.state_dict()["arrays"]


def _merge_net_state(net, zones, planes, v_down=None, n_far=0):
    """Arrays for :func:`adaptive_hold` on the ``merge`` network: ``planes`` a list of
    ``(route, to_gate_m, speed)`` for aircraft before the merge gate (on their first
    corridor's axis, ``to_gate_m`` from the gate along the route); ``v_down`` adds an
    aircraft 0.5 km past the gate at that speed; ``n_far`` more aircraft 5 km past it
    (beyond the downstream range)."""
    gate = route_gate_distances_m(net, 1.0)
    m = net.corridor_index("T2")
    rows = []
    for r, to_gate, v in planes:
        c = net.corridor_index(net.routes[r][0])
        spawn = zones.entry_m[c] - 1000.0 * zones.axis[c]
        rows.append((spawn + (gate[r, 1] - to_gate) * zones.axis[c], v, r, 0))
    past = ([(0.5e3, v_down)] if v_down is not None else []) + [(5e3, 60.0)] * n_far
    for beyond, v in past:
        rows.append((zones.entry_m[m] + beyond * zones.axis[m], v, 0, 1))
    pos = np.array([row[0] for row in rows])[None]
    rid = np.array([row[2] for row in rows])[None]
    route = np.array([[net.corridor_index(net.routes[r][0]), m] for r in rid[0]])[None]
    return (
        pos,
        np.array([row[1] for row in rows], dtype=float)[None],
        np.ones((1, len(rows)), dtype=bool),
        rid,
        route,
        np.array([row[3] for row in rows])[None],
    )


def _merge_zones(**kw):
    net = load_network("merge")
    zones = AdmissionZones.of(net, FlowConfig(mode="adaptive", **kw), 1.0)
    ((m, d_m),) = zones.merges[0]
    assert m == net.corridor_index("T2") and zones.merges[1] == ((m, d_m),)
    return net, zones, d_m


def test_adaptive_holds_an_entry_while_an_aircraft_is_abreast_on_the_other_branch():
    net, zones, d_m = _merge_zones()
    gap = zones.gap_m
    for n_far in (0, 1):  # either rank of entry point 0
        abreast = _merge_net_state(net, zones, [(1, d_m + 0.5 * gap, 50.0)], n_far=n_far)
        ahead = _merge_net_state(net, zones, [(1, d_m - 2.0 * gap, 50.0)], n_far=n_far)
        assert adaptive_hold(zones, *abreast)[0, 0]
        assert not adaptive_hold(zones, *ahead)[0, 0]


def test_adaptive_trail_gap_spaces_releases_at_one_entry_point():
    net, zones, d_m = _merge_zones()
    just_left = _merge_net_state(net, zones, [(0, d_m - 0.3e3, 40.0)])
    clear = _merge_net_state(net, zones, [(0, d_m - 0.6e3, 40.0)])
    assert zones.trail_m == pytest.approx(450.0)
    assert adaptive_hold(zones, *just_left)[0].tolist() == [True, False]
    assert not adaptive_hold(zones, *clear)[0].any()


def test_adaptive_spawn_guard_holds_while_other_traffic_passes_the_spawn_point():
    net, zones, d_m = _merge_zones()
    state = list(_merge_net_state(net, zones, [(1, 0.5 * d_m, 60.0)]))
    assert not adaptive_hold(zones, *state)[0].any()
    c0 = net.corridor_index("T0")
    normal = np.array([-zones.axis[c0][1], zones.axis[c0][0]])
    for offset, held in ((0.5 * zones.guard_m, True), (1.5 * zones.guard_m, False)):
        state[0] = (zones.spawn_m[0] + offset * normal)[None, None]  # entry 1's aircraft
        assert adaptive_hold(zones, *state)[0].tolist() == [held, False]


def test_adaptive_flux_admits_behind_free_flowing_traffic_and_holds_behind_a_slow_merge():
    net, zones, d_m = _merge_zones()
    # three aircraft on the approach from entry point 1, clear of every gap
    planes = [(1, f * d_m, 40.0) for f in (0.2, 0.4, 0.6)]
    fast = _merge_net_state(net, zones, planes, v_down=80.0)
    slow = _merge_net_state(net, zones, planes, v_down=40.0)
    floor = _merge_net_state(net, zones, planes, v_down=zones.floor_mps)
    assert not adaptive_hold(zones, *fast)[0, 0]
    assert adaptive_hold(zones, *slow)[0, 0]
    assert adaptive_hold(zones, *floor).all()
    # the same approach with nothing past the gate is judged at its own speed
    for v in (40.0, 70.0):
        alone = [(r, x, v) for r, x, _ in planes]
        empty = adaptive_hold(zones, *_merge_net_state(net, zones, alone))
        behind = adaptive_hold(zones, *_merge_net_state(net, zones, alone, v_down=v))
        assert np.array_equal(empty, behind[:, ::-1])  # one more in the air: ranks swap
    assert adaptive_hold(zones, *_merge_net_state(net, zones, planes))[0, 0]
    # a wider spacing per unit of reserve holds where the default admits
    _, tight, _ = _merge_zones(merge_spacing_km=1.0)
    assert adaptive_hold(tight, *fast)[0, 0]


def test_adaptive_flux_breaks_same_step_ties_between_entry_points():
    """At the flux threshold exactly one of two symmetric entry points may release, and
    which one rotates with the number of aircraft in the air."""
    net, zones, d_m = _merge_zones()
    planes = [(1, f * d_m, 40.0) for f in (0.2, 0.4, 0.6)]
    v_a = 40.0
    # reserve between the flux with one and with two more releases
    spacing = zones.spacing_m[net.corridor_index("T2")]
    one = (3 * v_a / d_m + v_a / d_m) * spacing
    two = one + v_a / d_m * spacing
    v_down = zones.floor_mps + 0.5 * (one + two)
    held = []
    for n_far in (0, 1):
        state = _merge_net_state(net, zones, planes, v_down=v_down, n_far=n_far)
        h = adaptive_hold(zones, *state)[0]
        assert h.sum() == 1
        held.append(int(np.flatnonzero(h)[0]))
    assert sorted(held) == [0, 1]


def test_adaptive_overload_turns_into_entry_delay():
    net = load_network("merge")
    dyn_cfg = EnvConfig(episode_s=400, metering_interval_s=4.0)
    flow_cfg = dyn_cfg.with_updates(flow=FlowConfig(mode="adaptive"))
    ctl = Stack(RuleBasedController(dyn_cfg.dynamics))
    fixed, _ = run_episode(net, ctl, 8, config=dyn_cfg, seed=1)
    adaptive, _ = run_episode(net, ctl, 8, config=flow_cfg, seed=1)
    sim = BatchedCorridorSim(net, 8, 1, flow_cfg, seed=1)
    demand = sim.spawn_time[0]
    d_fixed = entry_delay_s(fixed.spawn_step, demand, 1.0, fixed.num_steps)
    d_adapt = entry_delay_s(adaptive.spawn_step, demand, 1.0, adaptive.num_steps)
    assert (d_adapt >= 0).all() and d_adapt.mean() > d_fixed.mean() + 5.0
    assert (adaptive.spawn_step * 1.0 >= demand - 1e-9).all()


def test_scheduled_slots_keep_the_separation_at_every_merge():
    net = load_network("double_merge")
    cfg = EnvConfig(metering_interval_s=3.0, flow=FlowConfig(mode="scheduled"))
    sim = BatchedCorridorSim(net, 30, 2, cfg, seed=4)
    release = sim.release_time
    assert (release >= sim.spawn_time - 1e-9).all() and (release > sim.spawn_time).any()
    gate = route_gate_distances_m(net, cfg.approach_km)
    v = np.minimum(cfg.flow.planned_speed_kt * KT_TO_MPS, sim.v_max)
    width = cfg.separation_km * KM_TO_M / v
    for k in merge_positions(net).values():
        for e in range(2):
            on = k[sim.route_id[e]] >= 0
            rid = sim.route_id[e][on]
            t = release[e][on] + gate[rid, k[rid]] / v[e][on]
            order = np.argsort(t)
            gaps = np.diff(t[order])
            need = np.maximum(width[e][on][order][1:], width[e][on][order][:-1])
            assert (gaps >= need - 1e-9).all()
    entry_gap = 2.0 * cfg.separation_m / (cfg.spawn_speed_kt * KT_TO_MPS)
    for e in range(2):
        for ent in np.unique(sim.entry_id[e]):
            t = np.sort(release[e][sim.entry_id[e] == ent])
            assert (np.diff(t) >= entry_gap - 1e-9).all()


def test_scheduled_releases_leave_a_light_demand_alone():
    net = load_network("merge")
    demand = np.array([[0.0, 60.0, 120.0, 180.0]])
    out = scheduled_releases(
        net,
        demand,
        np.array([[0, 1, 0, 1]]),
        np.array([[0, 1, 0, 1]]),
        np.full((1, 4), 90.0),
        FlowConfig(mode="scheduled"),
        0.15,
        60.0,
        1.0,
    )
    assert np.array_equal(out, demand)


def test_entry_delay_is_counted_and_in_the_travel_time():
    delay = entry_delay_s(np.array([3, 10, -1, -1]), np.array([2.5, 4.0, 5.0, 99.0]), 1.0, 20)
    assert np.array_equal(delay[:3], [0.0, 6.0, 15.0]) and np.isnan(delay[3])
    net = load_network("merge")
    cfg = EnvConfig(episode_s=300, metering_interval_s=4.0, flow=FlowConfig(mode="adaptive"))
    rec, _ = run_episode(net, Stack(RuleBasedController(cfg.dynamics)), 6, config=cfg, seed=2)
    plain = travel_time_s(rec)
    rec.demand_time_s = BatchedCorridorSim(net, 6, 1, cfg, seed=2).spawn_time[0]
    waited = rec.spawn_step * rec.dt_s - rec.demand_time_s
    assert np.allclose(travel_time_s(rec) - plain, waited, equal_nan=True)
    m = flow_metrics(net, rec, a_max_mps2=cfg.dynamics.a_max_mps2)
    assert m["entry_delay_max_s"] >= m["entry_delay_mean_s"] > 0.0
    assert m["throughput_steady_per_min"] > 0.0
