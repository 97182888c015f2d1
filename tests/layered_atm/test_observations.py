import dataclasses
import math

import numpy as np
import pytest

from layered_atm.config import EnvConfig
from layered_atm.network import load_network, network_from_dict
from layered_atm.observations import (
    MIRROR_SIGN,
    NEIGHBOR_MIRROR_SIGN,
    OBS,
    OBS_DIM,
    Ownship,
    TurnBounds,
)
from layered_atm.rewards import flyable_speed
from layered_atm.sim import BatchedCorridorSim


def _transformed(net, angle, shift, mirror=False):
    """The network rotated by ``angle`` and shifted; with ``mirror``, first reflected
    across the x axis."""
    c, s = math.cos(angle), math.sin(angle)

    def tf(p):
        x, y = p[0], -p[1] if mirror else p[1]
        return [c * x - s * y + shift[0], s * x + c * y + shift[1]]

    return network_from_dict(
        {
            "name": net.name,
            "goal_offset_km": net.goal_offset_km,
            "corridors": [
                {"id": k.id, "entry": tf(k.entry_km), "exit": tf(k.exit_km), "width_km": k.width_km}
                for k in net.corridors
            ],
            "routes": [list(r) for r in net.routes],
        }
    )


@pytest.mark.parametrize("name", ["merge", "combined"])
@pytest.mark.parametrize(
    "angle, shift", [(0.7, (3.0, -2.0)), (math.pi, (0.0, 0.0)), (-2.1, (-7.5, 11.0))]
)
def test_observation_invariant_to_world_rotation_and_translation(name, angle, shift):
    base = load_network(name)
    moved = _transformed(base, angle, shift)
    cfg = EnvConfig(metering_interval_s=5.0)
    a = BatchedCorridorSim(base, 12, 1, config=cfg, seed=3, autoreset=False)
    b = BatchedCorridorSim(moved, 12, 1, config=cfg, seed=3, autoreset=False)
    oa, ob = a.reset(3), b.reset(3)
    rng = np.random.default_rng(0)
    for _ in range(120):
        np.testing.assert_allclose(oa.vector, ob.vector, atol=2e-4)
        np.testing.assert_allclose(oa.neighbors, ob.neighbors, atol=2e-4)
        np.testing.assert_array_equal(oa.neighbor_mask, ob.neighbor_mask)
        # the envelope, up to v_max (a straight path's is unbounded, ~1e10 m/s by round-off)
        v_max = a.config.dynamics.v_max_mps
        np.testing.assert_allclose(
            np.minimum(oa.turn_envelope_mps, v_max)[oa.active],
            np.minimum(ob.turn_envelope_mps, v_max)[ob.active],
            rtol=1e-6,
        )
        act = np.stack([rng.uniform(-0.075, 0.075, (1, 12)), rng.uniform(-1, 2, (1, 12))], -1)
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_allclose(ra.reward, rb.reward, atol=1e-6)
        oa, ob = ra.obs, rb.obs
    assert oa.active.sum() > 3


@pytest.mark.parametrize("name", ["split_merge", "combined"])
def test_mirrored_world_gives_the_mirrored_observation(name):
    """Reflect the network (and rotate it, for good measure); fly the reflected commands
    (omega -> -omega): every observation is the original times MIRROR_SIGN, every
    neighbour feature times NEIGHBOR_MIRROR_SIGN, the turn envelope and rewards equal."""
    base = load_network(name)
    mirrored = _transformed(base, 0.4, (1.0, 2.0), mirror=True)
    cfg = EnvConfig(metering_interval_s=5.0)
    a = BatchedCorridorSim(base, 10, 1, config=cfg, seed=4, autoreset=False)
    b = BatchedCorridorSim(mirrored, 10, 1, config=cfg, seed=4, autoreset=False)
    oa, ob = a.reset(4), b.reset(4)
    rng = np.random.default_rng(1)
    v_max = a.config.dynamics.v_max_mps
    for _ in range(120):
        np.testing.assert_allclose(oa.vector * MIRROR_SIGN, ob.vector, atol=2e-4)
        np.testing.assert_allclose(oa.neighbors * NEIGHBOR_MIRROR_SIGN, ob.neighbors, atol=2e-4)
        np.testing.assert_array_equal(oa.neighbor_mask, ob.neighbor_mask)
        np.testing.assert_allclose(
            np.minimum(oa.turn_envelope_mps, v_max)[oa.active],
            np.minimum(ob.turn_envelope_mps, v_max)[ob.active],
            rtol=1e-6,
        )
        act = np.stack([rng.uniform(-0.075, 0.075, (1, 10)), rng.uniform(-1, 2, (1, 10))], -1)
        ra, rb = a.step(act), b.step(act * np.array([-1.0, 1.0]))
        np.testing.assert_allclose(ra.reward, rb.reward, atol=1e-6)
        oa, ob = ra.obs, rb.obs
    assert oa.active.sum() > 3 and (oa.vector[..., OBS.heading_rel][..., 1] != 0).any()


def test_turn_envelope_is_the_flyable_speed_of_each_aircraft():
    # what the observation reports is the turn envelope of the aircraft's own state and
    # corridor (the reward's definition), in every phase, on a network with junctions
    sim = BatchedCorridorSim(load_network("combined"), 16, 2, seed=4, autoreset=False)
    obs = sim.reset(4)
    dyn = sim.config.dynamics
    rng = np.random.default_rng(1)
    phases = set()
    for _ in range(150):
        act = np.stack([rng.uniform(-0.02, 0.02, (2, 16)), rng.uniform(0, 2, (2, 16))], -1)
        obs = sim.step(act).obs
        frame = sim._frame()
        own = Ownship(sim.state, *sim._cos_sin, sim.active, sim.v_max)
        ref = flyable_speed(own, sim.leg_geometry, frame, TurnBounds.of(dyn))
        np.testing.assert_array_equal(obs.turn_envelope_mps[obs.active], ref[obs.active])
        phases |= set(frame.phase[obs.active].tolist())
    assert phases == {1, 2, 3}
    assert (obs.turn_envelope_mps >= dyn.v_min_mps).all()


def test_layout_names_each_entry_once_and_mirroring_flips_the_lateral_ones():
    covered = np.concatenate(
        [np.arange(OBS_DIM)[getattr(OBS, f.name)].reshape(-1) for f in dataclasses.fields(OBS)]
    )
    assert sorted(covered.tolist()) == list(range(OBS_DIM)) == list(range(len(MIRROR_SIGN)))
    lateral = [
        OBS.heading_rel,
        OBS.goal,
        OBS.neighbor1,
        OBS.neighbor2,
        OBS.next_heading,
        OBS.next_gate,
    ]  # each pair's second entry is lateral (y, or sin)
    flipped = [np.arange(OBS_DIM)[pair][1] for pair in lateral] + [OBS.d_center]
    assert sorted(np.flatnonzero(MIRROR_SIGN == -1).tolist()) == sorted(flipped)


def test_observation_layout_and_missing_neighbours():
    sim = BatchedCorridorSim(load_network("single"), 1, 4, seed=0)
    obs = sim.reset(0)
    assert obs.vector.shape == (4, 1, OBS_DIM) and obs.vector.dtype == np.float32
    v = obs.vector[:, 0]
    np.testing.assert_allclose((v[:, OBS.heading_rel] ** 2).sum(-1), 1.0, atol=1e-5)
    far = sim.config.sensing_radius_km
    for nb in (OBS.neighbor1, OBS.neighbor2):
        np.testing.assert_allclose(v[:, nb], np.tile([-far, 0], (4, 1)))
    np.testing.assert_allclose(v[:, OBS.nearest_distance], far)
    assert set(np.unique(v[:, OBS.phase])) <= {1.0, 2.0, 3.0}
    assert not obs.neighbor_mask.any()


def test_nearest_neighbours_sorted_and_within_radius():
    cfg = EnvConfig(max_neighbors=4, sensing_radius_km=1.5)
    sim = BatchedCorridorSim(load_network("single"), 8, 16, config=cfg, seed=1)
    obs = sim.reset(1)
    d = obs.neighbors[..., 4]
    m = obs.neighbor_mask
    assert np.all(d[m] <= 1.5 + 1e-6)
    dd = np.where(m, d, 1e9)
    assert np.all(np.diff(dd, axis=-1)[m[..., 1:]] >= -1e-6)
    # brute force: the first neighbour is the nearest active aircraft within range
    pos = obs.state[..., :2]
    for e in range(16):
        for i in range(8):
            dist = np.hypot(*(pos[e] - pos[e, i]).T) / 1000.0
            dist[i] = np.inf
            nearest = dist.min()
            if nearest <= 1.5:
                assert m[e, i, 0] and d[e, i, 0] == pytest.approx(nearest, abs=1e-4)
                np.testing.assert_allclose(
                    obs.vector[e, i, OBS.nearest_distance], nearest, atol=1e-4
                )
            else:
                assert not m[e, i, 0]


def test_goal_heading_entries_preview_the_next_corridor():
    net = load_network("combined")
    sim = BatchedCorridorSim(net, 1, 1, config=EnvConfig(), seed=0, autoreset=False)
    obs = sim.reset(0, route_ids=np.array([0]))  # R1: T0 -> T1 -> ...
    t0, t1 = net.corridor("T0"), net.corridor("T1")
    # spawned on T0's axis, heading along it, before its gate: align with T0 at its gate
    v = obs.vector[0, 0]
    np.testing.assert_allclose(v[OBS.next_heading], [1.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(v[OBS.next_gate], [sim.config.approach_km, 0.0], atol=1e-5)
    # inside T0 (on the axis, heading along it): align with T1's axis at T1's entry gate
    h0, h1 = t0.heading_rad, t1.heading_rad
    mid = np.add(t0.entry_km, t0.exit_km) / 2
    sim.state[0, 0, :3] = [mid[0] * 1000, mid[1] * 1000, h0]
    sim._update_cos_sin()
    v = sim._observe(sim._frame()).vector[0, 0]
    np.testing.assert_allclose(
        v[OBS.next_heading], [math.cos(h1 - h0), math.sin(h1 - h0)], atol=1e-5
    )
    d = np.subtract(t1.entry_km, mid)
    ego = [d[0] * math.cos(h0) + d[1] * math.sin(h0), -d[0] * math.sin(h0) + d[1] * math.cos(h0)]
    np.testing.assert_allclose(v[OBS.next_gate], ego, atol=1e-5)
    # on the last leg the final goal lies on the axis: align with the axis itself
    sim.leg[:] = len(net.routes[0]) - 1
    last = net.corridor(net.routes[0][-1])
    mid = np.add(last.entry_km, last.exit_km) / 2
    sim.state[0, 0, :3] = [mid[0] * 1000, mid[1] * 1000, last.heading_rad]
    sim._update_cos_sin()
    sim._refresh_geometry()
    v = sim._observe(sim._frame()).vector[0, 0]
    np.testing.assert_allclose(v[OBS.next_heading], [1.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(
        v[OBS.next_gate], [last.length_km / 2 + net.goal_offset_km, 0.0], atol=1e-5
    )
