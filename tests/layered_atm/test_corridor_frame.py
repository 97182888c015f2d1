import numpy as np

from layered_atm.corridor_frame import IN, POST, PRE, corridor_frame, phase_events


def test_frame_quantities_in_a_rotated_corridor():
    entry = np.array([[100.0, 200.0]])
    ang = np.deg2rad(30)
    axis = np.array([[np.cos(ang), np.sin(ang)]])
    length, width = np.array([1000.0]), np.array([200.0])
    normal = np.array([-axis[0, 1], axis[0, 0]])
    pts = [
        entry[0] - 50 * axis[0],
        entry[0] + 500 * axis[0] + 99 * normal,
        entry[0] + 500 * axis[0] - 101 * normal,
        entry[0] + 1200 * axis[0],
    ]
    f = corridor_frame(
        np.array(pts),
        np.repeat(entry, 4, 0),
        np.repeat(axis, 4, 0),
        np.repeat(length, 4),
        np.repeat(width, 4),
    )
    np.testing.assert_allclose(f.s, [-50, 500, 500, 1200])
    np.testing.assert_allclose(f.d_center, [0, 99, -101, 0], atol=1e-9)
    np.testing.assert_array_equal(f.phase, [PRE, IN, IN, POST])
    np.testing.assert_array_equal(f.inside, [False, True, False, False])
    np.testing.assert_allclose(f.d_entrance, [50, np.hypot(500, 99), np.hypot(500, 101), 1200])
    np.testing.assert_allclose(f.d_exit[3], 200)


def test_phase_transitions_are_classified():
    prev = np.array([PRE, PRE, IN, PRE, IN, POST, IN, IN])
    new = np.array([IN, IN, POST, POST, PRE, IN, IN, POST])
    d = np.array([10.0, 150.0, 0.0, 0.0, 0.0, 0.0, 0.0, -120.0])
    w = np.full(8, 200.0)
    ev = phase_events(prev, new, d, w)
    np.testing.assert_array_equal(ev.entered, [1, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(ev.gate_missed, [0, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(ev.exited, [0, 0, 1, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(ev.exit_missed, [0, 0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(ev.skipped, [0, 0, 0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(ev.reversed, [0, 0, 0, 0, 1, 1, 0, 0])
