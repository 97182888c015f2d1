import dataclasses

import numpy as np
import pytest

from layered_atm.config import EnvConfig
from layered_atm.corridor_frame import IN, POST, LegGeometry, corridor_frame, phase_events
from layered_atm.network import load_network
from layered_atm.observations import OBS, OBS_DIM, V_REF_MPS, Ownship, TurnBounds
from layered_atm.rewards import (
    TERMS,
    TRAINER_TERMS,
    CurriculumSchedule,
    RewardConfig,
    RewardWeights,
    combine,
    reward_terms,
)
from layered_atm.sim import BatchedCorridorSim


def _terms(state, prev_phase, reached, goal_heading, goal=None):
    n = state.shape[0]
    entry = np.zeros((n, 2))
    axis = np.tile([1.0, 0.0], (n, 1))
    length, width = np.full(n, 1000.0), np.full(n, 200.0)
    frame = corridor_frame(state[:, :2], entry, axis, length, width)
    events = phase_events(prev_phase, frame.phase, frame.d_center, width)
    own = Ownship(
        state, np.cos(state[:, 2]), np.sin(state[:, 2]), np.ones(n, bool), np.full(n, 90.0)
    )
    goal = np.tile([2000.0, 0.0], (n, 1)) if goal is None else goal
    leg = LegGeometry(entry, axis, length, width, goal, np.ones(n, bool), goal_heading)
    return reward_terms(
        own,
        leg,
        frame,
        events,
        reached,
        np.zeros(n),
        np.zeros(n),
        BOUNDS,
        np.zeros((n, OBS_DIM), np.float32),
        RewardConfig(),
    )


OMEGA, BRAKE, V_MIN = 0.075, 1.0, 15.0
BOUNDS = TurnBounds(OMEGA, BRAKE, V_MIN)


def test_goal_alignment_scores_the_heading_on_arrival_only():
    state = np.array([[2000.0, 0, 0.0, 50], [2000.0, 0, np.pi / 2, 50], [2000.0, 0, np.pi, 50]])
    hd = np.tile([1.0, 0.0], (3, 1))
    t = _terms(state, np.full(3, POST), np.array([True, True, False]), hd)
    np.testing.assert_allclose(t["goal_alignment"], [0.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(t["goal"], [1, 1, 0])


def test_leaving_through_the_exit_gate_pays_and_through_a_wall_end_costs():
    # both cross the exit gate line (x = 1000 m): one within the 200 m gate, one 150 m off
    state = np.array([[1010.0, 20.0, 0.0, 50], [1010.0, 150.0, 0.0, 50]])
    t = _terms(state, np.full(2, IN), np.zeros(2, bool), np.tile([1.0, 0.0], (2, 1)))
    np.testing.assert_array_equal(t["phase_bonus"], [1, 0])
    np.testing.assert_array_equal(t["phase_penalty"], [0, -1])


def test_every_term_is_weighted_and_the_curriculum_ramps_separation_then_collision():
    assert set(RewardWeights().as_dict()) == set(TERMS + TRAINER_TERMS)
    sched = CurriculumSchedule()
    early, mid, late = (sched.weights_at(p) for p in (0.0, 0.45, 1.0))
    assert early.separation == 0.0 and late.separation == RewardWeights().separation
    assert early.collision < mid.collision < late.collision
    terms = {k: np.ones(1) for k in TERMS}
    np.testing.assert_allclose(combine(terms, late), sum(late.as_dict().values()))


def test_turn_speed_penalizes_only_speeds_from_which_the_coming_turn_cannot_be_flown():
    # corridor along x to 1000 m; next gate 400 m past the exit, 45 deg off the axis,
    # heading turned 90 deg: an arc of radius 400 / (2 sin 45) = 283 m, 21.2 m/s at 0.075
    gate = np.array([1000.0, 0.0]) + 400.0 * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)])
    turn = np.tile([0.0, 1.0], (4, 1))
    r = 400.0 / (2 * np.sin(np.pi / 4))
    v_turn = OMEGA * r
    # 1) at the exit, slower than v_turn; 2) at the exit, 10 m/s faster; 3) 600 m before
    # the exit at the speed from which braking at 1 m/s^2 just reaches v_turn; 4) same
    # place, 10 m/s faster
    v_brake = np.sqrt(v_turn**2 + 2 * BRAKE * 600.0)
    state = np.array(
        [
            [1000.0, 0, 0, v_turn - 1],
            [1000.0, 0, 0, v_turn + 10],
            [400.0, 0, 0, v_brake],
            [400.0, 0, 0, v_brake + 10],
        ]
    )
    t = _terms(state, np.full(4, IN), np.zeros(4, bool), turn, goal=np.tile(gate, (4, 1)))
    np.testing.assert_allclose(
        t["turn_speed"], [0.0, -10 / V_REF_MPS, 0.0, -10 / V_REF_MPS], atol=0.02 / V_REF_MPS
    )
    # a straight continuation (next gate on the axis, same heading) sets no limit
    t = _terms(state, np.full(4, IN), np.zeros(4, bool), np.tile([1.0, 0.0], (4, 1)))
    np.testing.assert_array_equal(t["turn_speed"], 0.0)
    # where even the minimum speed cannot fly the turn, flying at it costs nothing
    # (a reversal 10 m past the exit: radius 5 m, 0.4 m/s at 0.075 rad/s)
    sharp = _terms(
        np.array([[1000.0, 0, 0, V_MIN], [1000.0, 0, 0, V_MIN + 10]]),
        np.full(2, IN),
        np.zeros(2, bool),
        np.tile([-1.0, 0.0], (2, 1)),
        goal=np.tile([1010.0, 0.0], (2, 1)),
    )
    np.testing.assert_allclose(sharp["turn_speed"], [0.0, -10 / V_REF_MPS], atol=1e-12)


def test_turn_envelope_kernel_equals_its_numpy_definition_in_every_phase():
    from layered_atm.kernels import turn_envelope_kernel
    from layered_atm.rewards import flyable_speed

    rng = np.random.default_rng(4)
    E, N = 7, 9
    state = np.concatenate(
        [
            rng.uniform(-1500, 3500, (E, N, 2)),
            rng.uniform(-3, 3, (E, N, 1)),
            rng.uniform(30, 90, (E, N, 1)),
        ],
        -1,
    )
    ang = rng.uniform(-np.pi, np.pi, (E, N))
    axis = np.stack([np.cos(ang), np.sin(ang)], -1)
    entry = rng.uniform(-200, 200, (E, N, 2))
    length = rng.uniform(1200, 2000, (E, N))
    g = rng.uniform(-np.pi, np.pi, (E, N))
    goal_heading = np.stack([np.cos(g), np.sin(g)], -1)
    goal = entry + (length + 500.0)[..., None] * axis
    width = np.full((E, N), 200.0)
    frame = corridor_frame(state[..., :2], entry, axis, length, width)
    assert set(np.unique(frame.phase)) == {1, 2, 3}
    cs = (np.cos(state[..., 2]), np.sin(state[..., 2]))
    own = Ownship(state, *cs, np.ones((E, N), bool), np.full((E, N), 90.0))
    leg = LegGeometry(entry, axis, length, width, goal, np.zeros((E, N), bool), goal_heading)
    ref = flyable_speed(own, leg, frame, TurnBounds(OMEGA, BRAKE, 60.0))
    got = turn_envelope_kernel(
        state,
        cs[0],
        cs[1],
        frame.phase,
        entry,
        axis,
        length,
        goal,
        goal_heading,
        frame.d_exit,
        OMEGA,
        BRAKE,
        60.0,
    )
    np.testing.assert_array_equal(got, ref)  # same operations, same rounding
    assert (ref > 60.0).any() and (ref == 60.0).any()  # both branches exercised


def _old_trainer_penalty(vector, active, time_penalty, lateral_penalty, lateral_cap):
    """The penalty a trainer subtracted from the simulator's reward before the
    ``time_penalty`` and ``lateral`` terms existed (from the pre-step observation)."""
    pen = time_penalty * active
    if lateral_penalty:
        phase = vector[..., OBS.phase]
        lateral = np.minimum(np.abs(vector[..., OBS.d_center].astype(np.float64)), lateral_cap)
        pen = pen + lateral_penalty * lateral * ((phase == 1) | (phase == 2)) * active
    return pen


@pytest.mark.parametrize("lateral", [0.0, 0.3])
def test_time_and_lateral_penalties_equal_the_old_trainer_side_shaping_to_the_bit(lateral):
    final = RewardWeights(time_penalty=0.5, lateral=lateral)
    base = dataclasses.replace(final, time_penalty=0.0, lateral=0.0)
    cap = 1.5  # low enough that some aircraft saturate it
    sims = [
        BatchedCorridorSim(
            load_network("single"),
            5,
            12,
            config=EnvConfig(episode_s=40.0),
            seed=3,
            reward_config=RewardConfig(lateral_cap=cap),
            curriculum=CurriculumSchedule(final=w),
            final_obs=True,
        )
        for w in (final, base)
    ]
    for sim in sims:
        sim.set_training_progress(0.45)  # separation and collision part-way up their ramps
    assert sims[0].weights.time_penalty == 0.5 and sims[0].weights.lateral == lateral
    rng = np.random.default_rng(0)
    saturated = lateral_steps = 0
    for _ in range(100):
        pre = sims[0].obs
        np.testing.assert_array_equal(pre.vector, sims[1].obs.vector)
        act = np.stack([rng.uniform(-0.1, 0.1, (12, 5)), rng.uniform(-2, 2, (12, 5))], -1)
        new, old = (sim.step(act) for sim in sims)
        want = old.reward - _old_trainer_penalty(pre.vector, pre.active, 0.5, lateral, cap)
        assert np.array_equal(new.reward, want)
        np.testing.assert_array_equal(new.reward_terms["time_penalty"], -1.0 * pre.active)
        d = np.abs(pre.vector[..., OBS.d_center].astype(np.float64))
        saturated += int((new.reward_terms["lateral"] == -cap).sum())
        lateral_steps += int((new.reward_terms["lateral"] < 0).sum())
        assert (new.reward_terms["lateral"] >= -np.minimum(d, cap)).all()
        assert list(new.reward_terms) == list(TERMS)
    assert saturated > 0 and lateral_steps > saturated


def test_the_curriculum_leaves_the_step_penalties_at_their_final_weight():
    final = RewardWeights(time_penalty=0.3, lateral=1.0)
    for p in (0.0, 0.45, 1.0):
        w = CurriculumSchedule(final=final).weights_at(p)
        assert (w.time_penalty, w.lateral) == (0.3, 1.0)
