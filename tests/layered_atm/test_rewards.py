import numpy as np

from layered_atm.corridor_frame import IN, POST, corridor_frame, phase_events
from layered_atm.rewards import TERMS, CurriculumSchedule, RewardWeights, combine, reward_terms


def _terms(state, prev_phase, reached, goal_heading):
    n = state.shape[0]
    entry = np.zeros((n, 2))
    axis = np.tile([1.0, 0.0], (n, 1))
    length, width = np.full(n, 1000.0), np.full(n, 200.0)
    frame = corridor_frame(state[:, :2], entry, axis, length, width)
    events = phase_events(prev_phase, frame.phase, frame.d_center, width)
    cs = (np.cos(state[:, 2]), np.sin(state[:, 2]))
    goal = np.tile([2000.0, 0.0], (n, 1))
    return reward_terms(state, cs, np.ones(n, bool), entry, axis, width, goal, goal_heading,
                        frame, events, reached, np.zeros(n), np.zeros(n))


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
    assert set(RewardWeights().as_dict()) == set(TERMS)
    sched = CurriculumSchedule()
    early, mid, late = (sched.weights_at(p) for p in (0.0, 0.45, 1.0))
    assert early.separation == 0.0 and late.separation == RewardWeights().separation
    assert early.collision < mid.collision < late.collision
    terms = {k: np.ones(1) for k in TERMS}
    np.testing.assert_allclose(combine(terms, late), sum(late.as_dict().values()))
