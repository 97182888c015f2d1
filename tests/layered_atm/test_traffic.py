import dataclasses
import math

import numpy as np
import pytest

from layered_atm.config import EnvConfig, SingleCorridorRandomization, TrafficConfig
from layered_atm.network import load_network
from layered_atm.traffic import plan_episodes, plan_network
from layered_atm.units import KT_TO_MPS
from layered_atm.validation import ConfigError


@pytest.mark.parametrize("name", ["merge", "double_merge", "split_merge", "combined"])
def test_goal_heading_is_the_next_axis_and_the_last_axis_on_the_last_leg(name):
    net = load_network(name)
    plan = plan_network(net, 1, len(net.routes), EnvConfig(), np.random.default_rng(0))
    for i in range(len(net.routes)):
        route = [net.corridor(c) for c in net.routes[plan.route_id[0, i]]]
        for leg in range(len(route)):
            nxt = route[min(leg + 1, len(route) - 1)]
            h = nxt.heading_rad
            np.testing.assert_allclose(
                plan.leg_goal_heading[0, i, leg], [math.cos(h), math.sin(h)], atol=1e-9
            )


def test_single_goal_heading_turns_by_the_ratio_of_the_goal_angle():
    r = SingleCorridorRandomization(
        goal_angle_deg_max=45.0, goal_offset_km_min=0.5, goal_heading_turn_ratio=2.0
    )
    cfg = EnvConfig(single=r)
    plan = plan_network(load_network("single"), 200, 2, cfg, np.random.default_rng(1))
    axis = plan.axis[:, 0]
    exit_ = plan.entry[:, 0] + plan.length[:, 0, None] * axis
    to_goal = plan.leg_goal[:, 0, 0] - exit_
    dist_km = np.hypot(to_goal[:, 0], to_goal[:, 1]) / 1000.0
    assert dist_km.min() >= 0.5 - 1e-9 and dist_km.max() <= 1.25 + 1e-9
    assert dist_km.max() - dist_km.min() > 0.5  # drawn, not fixed
    ang = np.arctan2(to_goal[:, 1], to_goal[:, 0]) - np.arctan2(axis[:, 1], axis[:, 0])
    hd = plan.leg_goal_heading[:, 0, 0]
    turn = np.arctan2(hd[:, 1], hd[:, 0]) - np.arctan2(axis[:, 1], axis[:, 0])
    wrap = np.angle(np.exp(1j * (turn - 2.0 * ang)))
    np.testing.assert_allclose(wrap, 0.0, atol=1e-9)
    assert np.abs(np.angle(np.exp(1j * ang))).max() > np.deg2rad(30)


def test_goal_offset_range_is_validated():
    with pytest.raises(ConfigError, match="goal_offset_km must be >= single.goal_offset_km_min"):
        SingleCorridorRandomization(goal_offset_km=1.0).validate()
    with pytest.raises(ConfigError, match="goal_heading_turn_ratio"):
        SingleCorridorRandomization(goal_heading_turn_ratio=3.0).validate()
    with pytest.raises(ConfigError, match="single.goal_gate must be true or false"):
        SingleCorridorRandomization(goal_gate="yes").validate()


# ---------------------------------------------------------------------------- stochastic
STOCHASTIC = TrafficConfig(mode="stochastic")


def _entry_slots(plan):
    """Per episode and aircraft: its entry point's index and its rank k there."""
    eid = plan.entry_id
    n = eid.shape[1]
    k = ((eid[:, :, None] == eid[:, None, :]) & (np.arange(n) < np.arange(n)[:, None])).sum(-1)
    return eid, k


@pytest.mark.parametrize("assignment", ["round_robin", "random"])
def test_stochastic_traffic_keeps_the_seeds_route_draw_and_slow_aircraft(assignment):
    net = load_network("combined")
    det = EnvConfig(route_assignment=assignment, num_slow=3)
    sto = dataclasses.replace(det, traffic=STOCHASTIC)
    a = plan_network(net, 5, 16, det, np.random.default_rng(3))
    b = plan_network(net, 5, 16, sto, np.random.default_rng(3))
    np.testing.assert_array_equal(a.v_max, b.v_max)  # the same slow aircraft
    if assignment == "random":
        np.testing.assert_array_equal(a.route_id, b.route_id)
    else:  # the round-robin list, shuffled: the same demand per route, another order
        np.testing.assert_array_equal(np.sort(a.route_id, 1), np.sort(b.route_id, 1))
        assert not np.array_equal(a.route_id, b.route_id)
    assert not np.array_equal(a.spawn_state, b.spawn_state)


@pytest.mark.parametrize("name", ["merge", "double_merge", "split_merge", "combined"])
def test_stochastic_spawns_lie_within_the_documented_jitter(name):
    net = load_network(name)
    cfg = EnvConfig(traffic=dataclasses.replace(STOCHASTIC, speed_jitter_kt=20.0), num_slow=2)
    det = plan_network(net, 200, 12, EnvConfig(), np.random.default_rng(0))
    plan = plan_network(net, 200, 12, cfg, np.random.default_rng(0))
    tr = cfg.traffic
    first = plan.route[..., 0]
    e = np.arange(200)[:, None]
    axis, entry = plan.axis[e, first], plan.entry[e, first]
    rel = plan.spawn_state[..., :2] - entry
    back_km = -(rel * axis).sum(-1) / 1000.0
    lat_km = (rel[..., 1] * axis[..., 0] - rel[..., 0] * axis[..., 1]) / 1000.0
    assert np.abs(back_km - cfg.approach_km).max() <= tr.spawn_along_jitter_km + 1e-9
    assert np.abs(lat_km).max() <= tr.spawn_lateral_jitter_km + 1e-9
    assert np.abs(lat_km).max() > 0.8 * tr.spawn_lateral_jitter_km  # drawn over the range
    hdg_err = np.angle(
        np.exp(1j * (plan.spawn_state[..., 2] - np.arctan2(axis[..., 1], axis[..., 0])))
    )
    assert np.degrees(np.abs(hdg_err)).max() <= tr.heading_jitter_deg + 1e-9
    speed_kt = plan.spawn_state[..., 3] / KT_TO_MPS
    assert speed_kt.min() >= cfg.dynamics.v_min_kt - 1e-9
    assert speed_kt.max() <= cfg.spawn_speed_kt + tr.speed_jitter_kt + 1e-9
    assert (plan.spawn_state[..., 3] <= plan.v_max + 1e-9).all()
    # releases: jittered about the slots, in order and the minimum gap apart per entry
    eid, k = _entry_slots(plan)
    assert np.abs(plan.spawn_time - det.spawn_time).max() > 0
    for ep in range(200):
        for entry_point in range(len(net.entry_corridors)):
            here = eid[ep] == entry_point
            t = plan.spawn_time[ep][here][np.argsort(k[ep][here])]
            assert (np.diff(t) >= tr.metering_min_gap_s - 1e-9).all()
    nominal = k * cfg.metering_interval_s
    late = plan.spawn_time - nominal
    assert late.min() >= -tr.metering_jitter_s - 1e-9
    assert late.max() <= cfg.metering_interval_s + tr.metering_jitter_s + 1e-9


def test_the_entry_release_order_is_drawn_per_episode():
    net = load_network("merge")
    plan = plan_network(net, 100, 2, EnvConfig(traffic=STOCHASTIC), np.random.default_rng(0))
    det = plan_network(net, 1, 2, EnvConfig(), np.random.default_rng(0))
    assert det.spawn_time[0, 0] < det.spawn_time[0, 1]  # entry T0 always first
    first_is_t0 = (plan.spawn_time[:, 0] < plan.spawn_time[:, 1]).mean()
    assert 0.2 < first_is_t0 < 0.8


def test_a_plan_of_one_episode_is_the_same_beside_others():
    net = load_network("combined")
    cfg = EnvConfig(traffic=STOCHASTIC, num_slow=2)
    together = plan_episodes(net, 9, [cfg] * 3, [5, 6, 7])
    alone = plan_network(net, 1, 9, cfg, np.random.default_rng(6))
    for f in dataclasses.fields(alone):
        np.testing.assert_array_equal(
            getattr(together, f.name)[1:2], getattr(alone, f.name), err_msg=f.name
        )


def test_traffic_settings_are_validated():
    with pytest.raises(ConfigError, match="traffic.mode"):
        EnvConfig(traffic=TrafficConfig(mode="random")).validate()
    with pytest.raises(ConfigError, match="traffic.heading_jitter_deg"):
        EnvConfig(traffic=TrafficConfig(heading_jitter_deg=120.0)).validate()
    with pytest.raises(ConfigError, match="traffic.metering_jitter_s"):
        EnvConfig(traffic=TrafficConfig(metering_jitter_s=-1.0)).validate()
    with pytest.raises(ConfigError, match="spawn point stays behind the entry gate"):
        EnvConfig(approach_km=0.2, traffic=STOCHASTIC).validate()
    with pytest.raises(ConfigError, match="queued aircraft start separated"):
        EnvConfig(spawn="queue", queue_gap_km=0.5, traffic=STOCHASTIC).validate()
    # magnitudes are not checked against the geometry while they are unused
    EnvConfig(approach_km=0.2).validate()
    cfg = EnvConfig(traffic=STOCHASTIC)
    assert EnvConfig.from_dict(cfg.to_dict()) == cfg
    assert (
        EnvConfig.from_dict({k: v for k, v in EnvConfig().to_dict().items() if k != "traffic"})
        == EnvConfig()
    )
