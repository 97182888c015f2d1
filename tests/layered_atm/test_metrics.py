import numpy as np
import pytest

from layered_atm.metrics import (
    EpisodeRecord,
    average_speed_kt,
    completion_pct,
    conformance_pct,
    episode_metrics,
    intervention_pct,
    throughput_per_min,
)
from layered_atm.units import KT_TO_MPS, MPS_TO_KT


def _record():
    # two aircraft, 10 steps, dt = 1 s. Aircraft 0 flies 10 steps at 100 kt along x,
    # phase 2 for steps 2..9 (8 steps) of which 6 inside; aircraft 1 spawns at step 4,
    # flies 6 steps at 60 kt and never reaches phase 2. LoS at steps 4 and 5.
    T, N = 10, 2
    v0, v1 = 100 * KT_TO_MPS, 60 * KT_TO_MPS
    pos = np.zeros((T, N, 2))
    pos[:, 0, 0] = v0 * np.arange(1, T + 1)
    pos[:, 1, 1] = 500.0
    pos[4:, 1, 0] = v1 * np.arange(1, 7)
    active = np.ones((T, N), bool)
    active[:4, 1] = False
    phase = np.ones((T, N), np.int8)
    phase[2:, 0] = 2
    inside = np.zeros((T, N), bool)
    inside[2:8, 0] = True
    los = np.zeros((T, N), bool)
    los[4:6, :] = True
    return EpisodeRecord(
        dt_s=1.0,
        pos=pos,
        speed=np.where(active, [v0, v1], 0.0),
        active=active,
        phase=phase,
        inside=inside,
        leg=np.zeros((T, N), int),
        los_sampled=los,
        los_exact=los | (np.arange(T) == 6)[:, None],
        min_dist_exact_m=np.where(los, 100.0, 1000.0),
        spawn_step=np.array([0, 4]),
        finish_step=np.array([9, -1]),
        route_id=np.zeros(2, int),
        v_max_mps=np.full(2, 90.0),
        route_length_m=np.full(2, 1000.0),
        spawn_pos=np.array([[0.0, 0.0], [0.0, 500.0]]),
    )


def test_metrics_on_hand_built_trajectories():
    rec = _record()
    c = rec.counters()
    assert conformance_pct(c["inside_steps"], c["phase2_steps"]) == pytest.approx(75.0)
    assert completion_pct(rec.finish_step >= 0) == pytest.approx(50.0)
    np.testing.assert_allclose(c["distance_m"], [100 * KT_TO_MPS * 10, 60 * KT_TO_MPS * 6])
    assert average_speed_kt(c["distance_m"], c["active_steps"], 1.0) == pytest.approx(80.0)
    # whole flight: aircraft 0 2 of 10 steps, aircraft 1 2 of 6 steps
    assert intervention_pct(c["los_sampled_steps"], c["active_steps"]) == pytest.approx(
        50 * (0.2 + 2 / 6)
    )
    # traversal window: aircraft 0 from step 2 (phase 2 first at its end), 2 of 8 steps in
    # loss of separation (3 of 8 exactly); aircraft 1 never reaches the gate
    np.testing.assert_array_equal(c["traversal_steps"], [8, 0])
    m = episode_metrics(rec)
    assert m["conformance_pct"] == pytest.approx(75.0)
    assert m["avg_speed_kt"] == pytest.approx(100.0)
    assert m["avg_speed_from_spawn_kt"] == pytest.approx(80.0)
    assert m["intervention_pct"] == pytest.approx(100 * 2 / 8)
    assert m["intervention_exact_pct"] == pytest.approx(100 * 3 / 8)
    assert m["intervention_flight_pct"] == pytest.approx(50 * (0.2 + 2 / 6))
    assert m["intervention_exact_flight_pct"] == pytest.approx(50 * (0.3 + 3 / 6))
    assert m["min_separation_km"] == pytest.approx(0.1)


def test_traversal_window_excludes_the_climb_from_the_spawn_speed():
    # one aircraft spawned at step 2, 1 km before the gate at 30 m/s, accelerating 2 m/s^2
    # up to 90 m/s; the gate is crossed during the step whose end first shows phase 2
    T, dt = 60, 1.0
    v = np.minimum(30.0 + 2.0 * np.arange(T - 2), 90.0)
    x = -1000.0 + np.cumsum(v)
    pos = np.zeros((T, 1, 2))
    pos[2:, 0, 0] = x
    pos[:2, 0, 0] = -1000.0
    active = np.zeros((T, 1), bool)
    active[2:] = True
    phase = np.where(pos[..., 0] >= 0.0, 2, 1).astype(np.int8)
    rec = EpisodeRecord(
        dt_s=dt,
        pos=pos,
        speed=np.zeros((T, 1)),
        active=active,
        phase=phase,
        inside=np.zeros((T, 1), bool),
        leg=np.zeros((T, 1), int),
        los_sampled=np.zeros((T, 1), bool),
        los_exact=np.zeros((T, 1), bool),
        min_dist_exact_m=np.full((T, 1), np.inf),
        spawn_step=np.array([2]),
        finish_step=np.array([-1]),
        route_id=np.zeros(1, int),
        v_max_mps=np.array([90.0]),
        route_length_m=np.array([np.nan]),
        spawn_pos=np.array([[-1000.0, 0.0]]),
    )
    k0 = int(np.argmax(x >= 0.0)) + 2  # the step during which the gate is crossed
    window = rec.traversal_window()[:, 0]
    assert window.sum() == T - k0 and window[k0] and not window[k0 - 1]
    m = episode_metrics(rec)
    start = pos[k0 - 1, 0, 0]  # the window opens at the start of the crossing step
    assert m["avg_speed_kt"] == pytest.approx((x[-1] - start) / (T - k0) * MPS_TO_KT)
    assert m["avg_speed_from_spawn_kt"] == pytest.approx((x[-1] + 1000.0) / (T - 2) * MPS_TO_KT)
    assert m["avg_speed_kt"] > m["avg_speed_from_spawn_kt"]


def test_throughput_sliding_window():
    exits = np.array([10.0, 20.0, 30.0, 100.0])
    t = np.array([30.0, 60.0, 90.0, 100.0])
    np.testing.assert_allclose(throughput_per_min(exits, t), [3, 3, 0, 1])  # window (t - 60, t]
    np.testing.assert_allclose(throughput_per_min(exits, t, window_s=30.0), [6, 0, 0, 2])
