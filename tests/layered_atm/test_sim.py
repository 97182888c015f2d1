import numpy as np
import pytest

from layered_atm.config import DynamicsConfig, EnvConfig
from layered_atm.kernels import pair_kernel
from layered_atm.network import load_network
from layered_atm.separation import pairwise_distance, segment_min_distance
from layered_atm.sim import BatchedCorridorSim
from layered_atm.validation import ConfigError


def _run(sim, steps, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        a = np.stack(
            [rng.uniform(-0.1, 0.1, sim.state.shape[:2]), rng.uniform(-1, 2, sim.state.shape[:2])],
            -1,
        )
        r = sim.step(a)
        out.append((sim.state.copy(), r.reward.copy(), r.obs.vector.copy()))
    return out


@pytest.mark.parametrize("name", ["single", "combined"])
def test_same_seed_same_episode(name):
    cfg = EnvConfig(route_assignment="random", num_slow=2)
    runs = []
    for _ in range(2):
        sim = BatchedCorridorSim(load_network(name), 6, 3, config=cfg, seed=42)
        runs.append(_run(sim, 80))
    for (s1, r1, o1), (s2, r2, o2) in zip(*runs):
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(o1, o2)
    first = BatchedCorridorSim(load_network(name), 6, 3, config=cfg, seed=42)
    other = BatchedCorridorSim(load_network(name), 6, 3, config=cfg, seed=43)
    assert not (
        np.array_equal(other.route_id, first.route_id)
        and np.array_equal(other.v_max, first.v_max)
        and np.array_equal(other.spawn_state, first.spawn_state)
    )


def test_episodes_reset_independently():
    cfg = EnvConfig(episode_s=30)
    sim = BatchedCorridorSim(load_network("single"), 3, 4, config=cfg, seed=0)
    sim.t[:] = [0, 10, 20, 29]
    r = sim.step(np.zeros((4, 3, 2)))
    np.testing.assert_array_equal(r.episode_end, [False, False, False, True])
    np.testing.assert_array_equal(sim.t, [1, 11, 21, 0])
    assert "episode_stats" in r.info and r.info["episode_stats"]["completion_pct"].shape == (1,)


def test_single_aircraft_flies_route_and_reveals_corridors_in_order():
    from controllers.rule_based import RuleBasedController

    dyn = DynamicsConfig.from_profile("authors_code")
    net = load_network("combined")
    sim = BatchedCorridorSim(
        net, 1, 1, config=EnvConfig(dynamics=dyn, episode_s=400), seed=0, autoreset=False
    )
    obs = sim.reset(0, route_ids=np.array([2]))
    ctl = RuleBasedController(dyn)
    legs = [0]
    for _ in range(400):
        r = sim.step(ctl.act(obs))
        obs = r.obs
        if sim.leg[0, 0] != legs[-1]:
            legs.append(int(sim.leg[0, 0]))
        if r.episode_end[0]:
            break
    assert legs == list(range(len(net.routes[2])))
    assert sim.done[0, 0] and sim.finish_step[0, 0] > 0
    assert not obs.active.any()  # removed from interaction once done


def test_metered_spawn_follows_schedule_and_queue_spawns_all_at_once():
    net = load_network("merge")
    cfg = EnvConfig(metering_interval_s=20.0)
    sim = BatchedCorridorSim(net, 6, 1, config=cfg, seed=0, autoreset=False)
    assert sim.spawned.sum() == 1
    for _ in range(60):
        sim.step(np.zeros((1, 6, 2)))
    # entries alternate (round robin), staggered by half an interval: t = 0, 10, 20, 30, 40, 50
    np.testing.assert_array_equal(sim.spawn_step[0], [0, 10, 20, 30, 40, 50])
    q = BatchedCorridorSim(net, 6, 1, config=EnvConfig(spawn="queue"), seed=0, autoreset=False)
    assert q.spawned.all()
    d = np.hypot(*(q.state[0, :, None, :2] - q.state[0, None, :, :2]).transpose(2, 0, 1))
    assert d[~np.eye(6, dtype=bool)].min() >= 1200 - 1e-6


def test_heterogeneous_speed_classes():
    cfg = EnvConfig(num_slow=3)
    sim = BatchedCorridorSim(load_network("combined"), 10, 2, config=cfg, seed=0)
    slow = np.isclose(sim.v_max, 140 * 0.5144444444)
    assert (slow.sum(-1) == 3).all()


def test_bad_arguments_are_rejected():
    with pytest.raises(ConfigError, match="num_agents"):
        BatchedCorridorSim(load_network("merge"), 0)
    sim = BatchedCorridorSim(load_network("merge"), 2)
    with pytest.raises(ConfigError, match="NaN"):
        sim.step(np.full((1, 2, 2), np.nan))
    with pytest.raises(ConfigError, match="spawn"):
        EnvConfig(spawn="teleport").validate()


@pytest.mark.parametrize("grid_min", [0, 10**9])  # the spatial hash, the all-pairs loop
def test_pair_kernel_matches_numpy_reference(grid_min):
    rng = np.random.default_rng(0)
    E, N = 7, 9
    p0 = rng.uniform(0, 800, (E, N, 2))
    p1 = p0 + rng.uniform(-90, 90, (E, N, 2))
    act = rng.random((E, N)) < 0.8
    vel = rng.normal(0, 50, (E, N, 2))
    ms, me, nc, pen = pair_kernel(p0, p1, vel, act, 150.0, 300.0, 1.0, grid_min)
    d1 = pairwise_distance(p1, act)
    seg = segment_min_distance(p0, p1, act)
    np.testing.assert_allclose(ms, d1.min(-1))
    np.testing.assert_allclose(me, np.minimum(seg, d1).min(-1))
    np.testing.assert_array_equal(nc, (np.minimum(seg, d1) < 150.0).sum(-1))
    delta = p1[:, None] - p1[:, :, None]
    dv = vel[:, None] - vel[:, :, None]
    closing = -(delta * dv).sum(-1) > 0
    expect = np.where(d1 < 300, (1 - d1 / 300) * (1 + closing), 0).sum(-1)
    np.testing.assert_allclose(pen, expect)


def test_exact_check_catches_crossing_between_steps():
    # two aircraft cross at the origin at mid-step, 90 m/s each: at the sampled steps they
    # are 127 m... apart on either side; exactly, they collide
    net = load_network("single")
    sim = BatchedCorridorSim(net, 2, 1, seed=0, autoreset=False)
    v = 90.0
    sim.state[0] = [[-45.0 - 200, 0.0, 0.0, v], [0.0, -45.0 - 200, np.pi / 2, v]]
    sim._update_cos_sin()
    sim.v_max[:] = v
    flags = []
    for _ in range(4):
        r = sim.step(np.zeros((1, 2, 2)))
        flags.append(
            (
                r.info["los_sampled"][0].copy(),
                r.info["los_exact"][0].copy(),
                r.info["min_dist_exact_m"][0].copy(),
            )
        )
    sampled_any = np.array([f[0] for f in flags]).any()
    exact_any = np.array([f[1] for f in flags]).any()
    assert exact_any and min(f[2].min() for f in flags) < 1e-6
    assert not sampled_any or exact_any


def test_reward_terms_are_zero_for_aircraft_not_in_the_air():
    sim = BatchedCorridorSim(load_network("merge"), 8, 3, seed=0)
    seen_inactive = 0
    for _ in range(60):
        r = sim.step(np.stack([np.full((3, 8), 0.02), np.full((3, 8), 1.0)], -1))
        inactive = ~r.info["active"]
        seen_inactive += int(inactive.sum())
        for name, value in r.reward_terms.items():
            assert np.all(value[inactive] == 0.0), name
        assert np.all(r.reward[inactive] == 0.0)
    assert seen_inactive > 0


def test_single_goal_with_heading_tolerance_needs_an_aligned_arrival():
    from layered_atm.config import SingleCorridorRandomization

    single = SingleCorridorRandomization(goal_heading_tolerance_deg=30.0)
    sim = BatchedCorridorSim(
        load_network("single"), 1, 2, config=EnvConfig(single=single), seed=0, autoreset=False
    )
    sim.reset(0)
    goal, hdg = sim.leg_goal[:, 0, 0], sim.leg_goal_heading[:, 0, 0]
    ang = np.arctan2(hdg[:, 1], hdg[:, 0])
    # both 10 m behind the goal, beyond the exit; episode 0 aligned, episode 1 at 60 deg
    heading = ang + np.array([0.0, np.pi / 3])
    sim.state[:, 0, :2] = goal - 10.0 * hdg
    sim.state[:, 0, 2] = heading
    sim.state[:, 0, 3] = 40.0
    sim.phase[:] = 3
    sim._update_cos_sin()
    r = sim.step(np.zeros((2, 1, 2)))
    np.testing.assert_array_equal(r.info["reached_goal"][:, 0], [True, False])


def test_single_goal_gate_is_reached_on_crossing_its_line_not_on_entering_the_circle():
    from layered_atm.config import SingleCorridorRandomization

    single = SingleCorridorRandomization(goal_gate=True)
    sim = BatchedCorridorSim(
        load_network("single"), 1, 3, config=EnvConfig(single=single), seed=0, autoreset=False
    )
    sim.reset(0)
    goal, hdg = sim.leg_goal[:, 0, 0], sim.leg_goal_heading[:, 0, 0]
    normal = np.stack([-hdg[:, 1], hdg[:, 0]], -1)
    ang = np.arctan2(hdg[:, 1], hdg[:, 0])
    # one 40 m/s step along the goal heading from: 0) 30 m before the line (crosses it),
    # 1) 100 m before it (inside the 0.35 km circle, stays before the line),
    # 2) 30 m before it but 0.4 km to the side (crosses the line outside the gate)
    back = np.array([30.0, 100.0, 30.0])[:, None]
    side = np.array([0.0, 0.0, 400.0])[:, None]
    sim.state[:, 0, :2] = goal - back * hdg + side * normal
    sim.state[:, 0, 2] = ang
    sim.state[:, 0, 3] = 40.0
    sim.phase[:] = 3
    sim._update_cos_sin()
    r = sim.step(np.zeros((3, 1, 2)))
    np.testing.assert_array_equal(r.info["reached_goal"][:, 0], [True, False, False])

    circle = BatchedCorridorSim(
        load_network("single"), 1, 3, config=EnvConfig(), seed=0, autoreset=False
    )
    circle.reset(0)
    goal, hdg = circle.leg_goal[:, 0, 0], circle.leg_goal_heading[:, 0, 0]
    circle.state[:, 0, :2] = goal - 100.0 * hdg
    circle.state[:, 0, 2] = np.arctan2(hdg[:, 1], hdg[:, 0])
    circle.state[:, 0, 3] = 40.0
    circle.phase[:] = 3
    circle._update_cos_sin()
    assert circle.step(np.zeros((3, 1, 2))).info["reached_goal"][:, 0].all()


def test_final_obs_is_the_observation_before_the_autoreset():
    net = load_network("single")
    cfg = EnvConfig(episode_s=12.0)
    keep = BatchedCorridorSim(net, 5, 3, config=cfg, seed=4, autoreset=False)
    auto = BatchedCorridorSim(net, 5, 3, config=cfg, seed=4, final_obs=True)
    action = np.zeros((3, 5, 2))
    for _ in range(cfg.num_steps):
        a, b = keep.step(action), auto.step(action)
    assert a.episode_end.all() and b.episode_end.all() and "final_obs" in b.info
    for k in ("vector", "neighbors", "neighbor_mask", "active", "turn_envelope_mps"):
        np.testing.assert_array_equal(getattr(b.info["final_obs"], k), getattr(a.obs, k))
    # the returned observation is the restarted episode's
    assert not np.array_equal(b.obs.vector, a.obs.vector)


# ---------------------------------------------------------------------------- stochastic traffic
@pytest.mark.parametrize("spawn", ["metered", "queue"])
@pytest.mark.parametrize("name", ["merge", "double_merge", "split_merge", "combined"])
def test_stochastic_spawns_never_start_within_the_separation(name, spawn):
    from controllers.rule_based import RuleBasedController
    from layered_atm.config import TrafficConfig

    # a loose metering (3 s slots, 3 s jitter, no minimum gap) spawns often at once
    traffic = TrafficConfig(mode="stochastic", metering_jitter_s=3.0, metering_min_gap_s=0.0)
    cfg = EnvConfig(spawn=spawn, metering_interval_s=3.0, traffic=traffic, episode_s=120)
    sim = BatchedCorridorSim(load_network(name), 12, 8, config=cfg, seed=1, autoreset=False)
    ctl = RuleBasedController(cfg.dynamics)
    obs = sim.reset(1)
    closest = np.inf
    new = sim.spawned.copy()
    spawned = 0
    for _ in range(cfg.num_steps):
        pos = sim.state[..., :2]
        d = np.hypot(*(pos[:, :, None] - pos[:, None, :]).transpose(3, 0, 1, 2))
        pair = new[:, :, None] & sim.active[:, None, :] & ~np.eye(12, dtype=bool)
        if pair.any():
            closest = min(closest, d[pair].min())
        spawned += int(new.sum())
        res = sim.step(ctl.act(obs))
        obs, new = res.obs, res.info["spawned_now"]
    assert spawned > 8 * 6
    assert closest >= cfg.separation_m


def test_ended_episodes_are_frozen_without_autoreset():
    cfg = EnvConfig(episode_s=30)
    sim = BatchedCorridorSim(load_network("merge"), 3, 3, config=cfg, seed=0, autoreset=False)
    sim.t[1] = 29  # episode 1 ends at its time limit in the next step
    sim.spawned[2] = sim.done[2] = True  # episode 2: every aircraft done, so ended already
    np.testing.assert_array_equal(sim.ended, [False, False, True])
    push = np.stack([np.full((3, 3), 0.05), np.full((3, 3), 2.0)], -1)
    r = sim.step(push)
    np.testing.assert_array_equal(r.episode_end, [False, True, False])
    np.testing.assert_array_equal(sim.ended, [False, True, True])
    frozen = {k: getattr(sim, k).copy() for k in ("state", "t", "spawned", "phase")}
    counters = {k: v.copy() for k, v in sim.counters.items()}
    for _ in range(5):
        r = sim.step(push)
        np.testing.assert_array_equal(r.episode_end, [False, False, False])
        assert not r.info["active"][1:].any()
    for k, v in frozen.items():
        np.testing.assert_array_equal(getattr(sim, k)[1:], v[1:], err_msg=k)
    for k, v in counters.items():
        np.testing.assert_array_equal(sim.counters[k][1:], v[1:], err_msg=k)
    assert sim.t[0] == 6 and not np.array_equal(sim.state[0], frozen["state"][0])


def test_plans_drawn_per_episode_make_each_episode_a_simulator_of_its_own():
    import dataclasses

    from layered_atm.config import TrafficConfig
    from layered_atm.traffic import plan_episodes

    cfg = EnvConfig(traffic=TrafficConfig(mode="stochastic"), num_slow=2, route_assignment="random")
    configs = [cfg, dataclasses.replace(cfg, num_slow=0), cfg]
    net = load_network("combined")
    batch = BatchedCorridorSim(net, 7, 3, config=cfg, autoreset=False)
    obs = batch.reset(plan=plan_episodes(net, 7, configs, [4, 5, 6]))
    for e, (c, s) in enumerate(zip(configs, (4, 5, 6), strict=True)):
        alone = BatchedCorridorSim(net, 7, 1, config=c, seed=s, autoreset=False)
        for k in ("spawn_state", "spawn_time", "route_id", "v_max", "state", "spawned"):
            np.testing.assert_array_equal(getattr(batch, k)[e], getattr(alone, k)[0], err_msg=k)
        np.testing.assert_array_equal(obs.vector[e], alone.obs.vector[0])
    with pytest.raises(
        ConfigError, match="the plan holds 2 episodes of 7 aircraft; this simulator flies 3 of 7"
    ):
        batch.reset(plan=plan_episodes(net, 7, configs[:2], [1, 2]))


def test_metered_spawn_checks_match_the_all_pairs_rule():
    """The per-entry sort and the candidates-only distances give the all-pairs rule's
    answer on random scenes (release-time ties, several entry points, any traffic); the
    distance check alone (the look-ahead: the next test)."""
    cfg = EnvConfig(spawn_lookahead_s=0.0)
    sim = BatchedCorridorSim(load_network("combined"), 12, 6, config=cfg, seed=0)
    rng = np.random.default_rng(5)
    E, N = 6, 12
    idx = np.arange(N)
    clear = 2.0 * sim.config.separation_m
    for _ in range(40):
        sim.entry_id = rng.integers(0, 3, (E, N))
        sim.release_time = rng.integers(0, 4, (E, N)).astype(float)
        sim.spawn_state = rng.uniform(0, 1500, (E, N, 4))
        sim.state = rng.uniform(0, 1500, (E, N, 4))
        sim.spawned = rng.random((E, N)) < 0.5
        sim.done = sim.spawned & (rng.random((E, N)) < 0.3)
        waiting = ~sim.spawned
        cand = waiting & (rng.random((E, N)) < 0.7)
        # the all-pairs rule
        same = sim.entry_id[:, :, None] == sim.entry_id[:, None, :]
        st = sim.release_time
        earlier = (st[:, None, :] < st[:, :, None]) | (
            (st[:, None, :] == st[:, :, None]) & (idx[None, None, :] < idx[None, :, None])
        )
        want = cand & ~(same & earlier & waiting[:, None, :]).any(-1)
        np.testing.assert_array_equal(cand & sim._first_waiting_at_entry(waiting), want)
        d = sim.spawn_state[:, :, None, :2] - sim.state[:, None, :, :2]
        dist = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
        blocked = (sim.active[:, None, :] & (dist < clear)).any(-1)
        np.testing.assert_array_equal(sim._clear_of_traffic(cand), cand & ~blocked)
        p = sim.spawn_state[..., :2]
        d = p[:, :, None, :] - p[:, None, :, :]
        near = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2) < clear
        lower = idx[None, None, :] < idx[None, :, None]
        want = cand & ~(cand[:, None, :] & near & lower).any(-1)
        np.testing.assert_array_equal(sim._apart_from_lower(cand), want)


def test_spawn_lookahead_holds_a_release_toward_approaching_traffic():
    """An aircraft 350 m from the spawn point (beyond the 0.3 km distance check) flying
    head-on toward the released aircraft's spawn state blocks the release only with
    ``spawn_lookahead_s``; one flying away never does. On random scenes the look-ahead
    blocks exactly where the sampled straight-flight distance over [0, T] falls below
    0.3 km."""
    horizon = 20.0
    sims = {
        T: BatchedCorridorSim(
            load_network("merge"), 2, 1, config=EnvConfig(spawn_lookahead_s=T), seed=0
        )
        for T in (0.0, horizon)
    }
    cand = np.array([[True, False]])
    for heading, blocked_with_lookahead in ((np.pi, True), (0.0, False)):
        for T, sim in sims.items():
            sim.spawn_state = np.array([[[0.0, 0.0, 0.0, 31.0], [0.0, 0.0, 0.0, 31.0]]])
            sim.state = np.array([[[0.0, 0.0, 0.0, 31.0], [350.0, 0.0, heading, 31.0]]])
            sim.spawned = np.array([[False, True]])
            sim.done = np.zeros((1, 2), dtype=bool)
            released = sim._clear_of_traffic(cand)[0, 0]
            assert released == (T == 0.0 or not blocked_with_lookahead)
    sim = BatchedCorridorSim(
        load_network("merge"), 8, 4, config=EnvConfig(spawn_lookahead_s=horizon), seed=0
    )
    rng = np.random.default_rng(3)
    ts = np.linspace(0.0, horizon, 4001)
    clear = 2.0 * sim.config.separation_m
    outcomes = set()
    for _ in range(20):
        sim.spawn_state = np.concatenate(
            (
                rng.uniform(0, 3000, (4, 8, 2)),
                rng.uniform(-np.pi, np.pi, (4, 8, 1)),
                rng.uniform(31, 90, (4, 8, 1)),
            ),
            axis=-1,
        )
        sim.state = np.concatenate(
            (
                rng.uniform(0, 3000, (4, 8, 2)),
                rng.uniform(-np.pi, np.pi, (4, 8, 1)),
                rng.uniform(31, 90, (4, 8, 1)),
            ),
            axis=-1,
        )
        sim.spawned = rng.random((4, 8)) < 0.5
        sim.done = np.zeros((4, 8), dtype=bool)
        cand = ~sim.spawned
        got = sim._clear_of_traffic(cand)
        for e, i in zip(*np.nonzero(cand)):
            s, o = sim.spawn_state[e, i], sim.state[e]
            vs = s[3] * np.array([np.cos(s[2]), np.sin(s[2])])
            vo = o[:, 3:4] * np.column_stack((np.cos(o[:, 2]), np.sin(o[:, 2])))
            path = (o[None, :, :2] + ts[:, None, None] * vo) - (s[:2] + ts[:, None] * vs)[:, None]
            least = np.hypot(path[..., 0], path[..., 1]).min(axis=0)[sim.active[e]]
            if least.size and np.abs(least - clear).min() < 0.5:
                continue  # too close to the threshold for the sampled reference
            assert got[e, i] == (least.size == 0 or least.min() >= clear)
            outcomes.add(bool(got[e, i]))
    assert outcomes == {True, False}


@pytest.mark.parametrize("value", [-1.0, float("nan")])
def test_bad_spawn_lookahead_names_the_field(value):
    with pytest.raises(ConfigError, match="spawn_lookahead_s"):
        EnvConfig(spawn_lookahead_s=value).validate()
