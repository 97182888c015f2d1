import dataclasses

import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm import EnvConfig, Stack, load_network
from layered_atm.config import DynamicsConfig
from layered_atm.metrics import episode_metrics
from layered_atm.rollout import run_episode


@pytest.mark.parametrize("profile", ["paper", "authors_code"])
@pytest.mark.parametrize("route", [0, 2, 4])
def test_single_aircraft_completes_combined_routes_in_conformance(profile, route):
    dyn = DynamicsConfig.from_profile(profile)
    rec, _ = run_episode(
        load_network("combined"),
        Stack(RuleBasedController(dyn)),
        1,
        EnvConfig(dynamics=dyn, episode_s=500),
        seed=0,
        route_ids=np.array([route]),
    )
    m = episode_metrics(rec)
    assert m["completion_pct"] == 100.0
    assert m["conformance_pct"] == 100.0
    assert m["avg_speed_kt"] > (90.0 if profile == "paper" else 165.0)


def test_commands_within_limits_and_zero_for_inactive():
    dyn = DynamicsConfig()
    from layered_atm.sim import BatchedCorridorSim

    sim = BatchedCorridorSim(load_network("merge"), 6, 2, seed=0)
    obs = sim.reset(0)
    cmd = RuleBasedController(dyn).act(obs)
    assert np.all(np.abs(cmd[..., 0]) <= dyn.omega_max_radps)
    assert np.all((cmd[..., 1] >= dyn.a_min_mps2) & (cmd[..., 1] <= dyn.a_max_mps2))
    assert np.all(cmd[~obs.active] == 0.0)


@pytest.mark.parametrize(
    "start", [(2667.0, -600.0, 0.0), (2400.0, -600.0, 0.0), (2667.0, -500.0, 0.3)]
)
def test_an_aircraft_past_its_last_exit_turns_onto_the_goal_instead_of_circling_it(start):
    """At 90 m/s a full-rate turn (0.075 rad/s) has a 1.2 km radius; with the goal abeam
    0.5-0.6 km away that circle never comes within the 0.35 km goal threshold. The speed
    bound past the last exit slows the aircraft until the turn onto the goal fits."""
    from layered_atm.dynamics import step_dynamics
    from layered_atm.network import network_from_dict
    from layered_atm.sim import BatchedCorridorSim

    net = network_from_dict(
        {
            "name": "one",
            "corridors": [{"id": "A", "entry": [0, 0], "exit": [2, 0]}],
            "routes": [["A"]],
        }
    )
    dyn = DynamicsConfig()
    obs = BatchedCorridorSim(net, 1, 1, seed=0).reset(0)
    assert obs.last_leg[0, 0]
    goal = obs.goal[0, 0].copy()  # 0.667 km beyond the exit, on the axis
    ctrl = RuleBasedController(dyn)
    state = np.array([[[*start, dyn.v_max_mps]]])
    v_cap = np.full((1, 1), dyn.v_max_mps)
    reached = None
    for t in range(200):
        o = dataclasses.replace(obs, state=state, active=np.ones((1, 1), dtype=bool))
        state = step_dynamics(state, ctrl.act(o), dyn, v_cap)
        if np.hypot(*(state[0, 0, :2] - goal)) < 350.0:
            reached = t
            break
    assert reached is not None and reached < 100


def _line_observer(dyn: DynamicsConfig):
    """A function from a state ``(1, 2, 4)`` of two airborne aircraft on one 40 km
    corridor along +x to the observation the simulator builds for it."""
    from layered_atm.network import network_from_dict
    from layered_atm.sim import BatchedCorridorSim

    net = network_from_dict(
        {
            "name": "line",
            "corridors": [{"id": "A", "entry": [0, 0], "exit": [40, 0]}],
            "routes": [["A"]],
        }
    )
    sim = BatchedCorridorSim(net, 2, 1, config=EnvConfig(dynamics=dyn), seed=0)
    sim.reset(0)

    def observe(state: np.ndarray):
        sim.state[:] = state
        sim.spawned[:] = True
        sim._update_cos_sin()
        return sim._observe(sim._frame())

    return observe


def test_of_two_converging_aircraft_abreast_only_the_one_behind_brakes():
    """160 m apart abreast, headings converging by 10 degrees each, the second 10 m
    further along: in its own heading frame each sees the other slightly ahead, but
    along the bisector of the headings only the second leads."""
    dyn = DynamicsConfig.from_profile("paper")
    th = np.radians(10.0)
    state = np.array([[[3000.0, 80.0, -th, 50.0], [3010.0, -80.0, th, 50.0]]])
    accel = RuleBasedController(dyn).act(_line_observer(dyn)(state))[0, :, 1]
    assert accel[0] == dyn.a_min_mps2
    assert accel[1] > 0.0


@pytest.mark.parametrize("bound", [True, False])
def test_a_follower_keeps_the_minimum_gap_behind_a_leader_braking_to_v_min(bound):
    """The leader, 1.5 km ahead and 15 m/s slower, brakes at full rate to v_min (45 s);
    a follower that only reacts to the gap closes at 15 m/s throughout and runs into
    it; the braking bound makes it brake early enough to stay separated (the speed
    loop's lag, ``k_speed``, costs part of ``gap_min_m``: 227 m at the closest). With
    ``follow_braking_bound`` off (a trainer's teacher) the follower runs into it."""
    from controllers.rule_based import RuleParams
    from layered_atm.dynamics import step_dynamics

    dyn = DynamicsConfig.from_profile("paper")
    ctl = RuleBasedController(dyn, RuleParams(follow_braking_bound=bound))
    observe = _line_observer(dyn)
    state = np.array([[[2000.0, 0.0, 0.0, 90.0], [3500.0, 0.0, 0.0, 75.0]]])
    v_cap = np.full((1, 2), dyn.v_max_mps)
    gaps = []
    for _ in range(150):
        cmd = ctl.act(observe(state))
        cmd[0, 1] = [0.0, dyn.a_min_mps2]
        state = step_dynamics(state, cmd, dyn, v_cap)
        gaps.append(state[0, 1, 0] - state[0, 0, 0])
    assert state[0, 1, 3] == dyn.v_min_mps
    separated = min(gaps) >= 1000.0 * EnvConfig().separation_km
    assert separated == bound
