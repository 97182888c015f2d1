import math

import numpy as np
import pytest

from layered_atm.config import EnvConfig, SingleCorridorRandomization
from layered_atm.network import load_network
from layered_atm.traffic import plan_network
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
