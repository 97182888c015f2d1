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
    merge_corridors,
    merge_positions,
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
        ({"planned_speed_kt": float("nan")}, "flow.planned_speed_kt"),
        ({"slot_spacing_km": -0.1}, "flow.slot_spacing_km"),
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


def test_fixed_releases_at_the_demand_times():
    net = load_network("combined")
    sim = BatchedCorridorSim(net, 12, 2, EnvConfig(), seed=3)
    assert np.array_equal(sim.release_time, sim.spawn_time)
    assert sim.flow_zones is None and "release_time" in sim.state_dict()["arrays"]


def _merge_zone_state(other_to_gate_m: float):
    """One aircraft on the merge's second route, ``other_to_gate_m`` from the merge gate."""
    net = load_network("merge")
    zones = AdmissionZones.of(net, FlowConfig(mode="adaptive"), 1.0)
    gate = route_gate_distances_m(net, 1.0)
    c1 = net.corridor_index("T1")
    along = gate[1, 1] - other_to_gate_m  # route distance from its spawn point
    entry = zones.entry_m[c1] - 1000.0 * zones.axis[c1]  # its spawn point
    pos = entry + along * zones.axis[c1]
    route = np.array([[[0, 2], [c1, 2]]])
    args = (
        np.array([[[0.0, 0.0], pos]]),
        np.array([[30.0, 50.0]]),
        np.array([[False, True]]),
        np.array([[0, 1]]),
        route,
        np.array([[0, 0]]),
    )
    return zones, gate, args


def test_adaptive_holds_an_entry_while_an_aircraft_is_abreast_on_the_other_branch():
    zones, gate, args = _merge_zone_state(0.0)
    d_m = gate[0, 1]  # entry 0's spawn point to the merge gate
    _, _, abreast = _merge_zone_state(d_m + 0.5 * zones.gap_m)
    _, _, ahead = _merge_zone_state(d_m - 1.5 * zones.gap_m)
    assert adaptive_hold(zones, *abreast)[0, 0]
    assert not adaptive_hold(zones, *ahead)[0, 0]


def test_adaptive_holds_the_entries_of_a_merge_whose_approach_is_full():
    net = load_network("merge")
    zones = AdmissionZones.of(net, FlowConfig(mode="adaptive"), 1.0)
    ((m, d_m),) = zones.merges[0]
    assert m == net.corridor_index("T2")
    c0 = net.corridor_index("T0")
    spawn = zones.entry_m[c0] - 1000.0 * zones.axis[c0]

    def hold(count: int) -> np.ndarray:
        """Aircraft ahead on entry 0's first corridor, evenly spread up to the gate of
        the merge, all well clear of entry 0's own abreast distance."""
        along = np.linspace(d_m - 3 * zones.gap_m, 2 * zones.gap_m, count)
        pos = spawn + along[:, None] * zones.axis[c0]
        return adaptive_hold(
            zones,
            pos[None],
            np.full((1, count), 40.0),
            np.ones((1, count), dtype=bool),
            np.zeros((1, count), dtype=np.int64),
            np.broadcast_to(np.array([c0, m]), (1, count, 2)).copy(),
            np.zeros((1, count), dtype=np.int64),
        )[0]

    full = int(np.ceil(d_m / zones.spacing_m))
    assert hold(full).all()  # both entry points feed the full approach
    assert not hold(2).any()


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
