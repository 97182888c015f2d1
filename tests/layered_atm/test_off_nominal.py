"""The off-nominal world: perception, wind, actuation, non-cooperative aircraft, hooks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm.actuation import ActuationConfig
from layered_atm.config import EnvConfig
from layered_atm.flow_metrics import pair_min_distance_m, separation_by_cooperation
from layered_atm.network import load_network
from layered_atm.noncooperative import NonCooperativeConfig, draw_roles, non_yielding
from layered_atm.perception import PerceptionConfig, SensedWorld, coasted_pairs, sensed_pairs
from layered_atm.random_streams import CH_DROPOUT, normal, pair_uniform, uniform
from layered_atm.rollout import run_episode, run_episodes
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import Stack
from layered_atm.units import KT_TO_MPS
from layered_atm.validation import ConfigError
from layered_atm.wind import WindConfig, episode_mean_wind, initial_gust, next_gust

MERGE = load_network("merge")


class Zero:
    """Zero commands: hold heading and speed."""

    def act(self, obs):
        return np.zeros(obs.active.shape + (2,))


class Constant:
    def __init__(self, omega: float, a: float) -> None:
        self.cmd = (omega, a)

    def act(self, obs):
        out = np.zeros(obs.active.shape + (2,))
        out[..., 0], out[..., 1] = self.cmd
        return out


def sim_of(n: int = 6, envs: int = 1, **parts) -> BatchedCorridorSim:
    cfg = EnvConfig(spawn="queue", episode_s=200.0, **parts)
    return BatchedCorridorSim(MERGE, n, envs, config=cfg, seed=3, autoreset=False)


# ---------------------------------------------------------------- random streams
def test_compiled_pair_uniform_is_the_numpy_hash():
    key = np.uint64(123456789123)
    for step, i, j in [(0, 0, 1), (7, 3, 2), (1000, 39, 0)]:
        want = uniform(np.array([key]), CH_DROPOUT, step, i, j)[0]
        assert pair_uniform(key, step, i, j) == want


def test_normal_stream_is_standard_and_keyed():
    z = normal(np.uint64(5), 2, np.arange(200_000))
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert not np.array_equal(z[:100], normal(np.uint64(6), 2, np.arange(100)))
    np.testing.assert_array_equal(z[:100], normal(np.uint64(5), 2, np.arange(100)))


def test_roles_are_disjoint_counts():
    nc, fa = draw_roles(np.arange(50, dtype=np.uint64), 10, 2, 3)
    assert (nc.sum(-1) == 2).all() and (fa.sum(-1) == 3).all() and not (nc & fa).any()
    assert len({tuple(r) for r in nc}) > 5  # differs between episodes
    with pytest.raises(ConfigError, match="exceeds the number of aircraft"):
        draw_roles(np.zeros(1, dtype=np.uint64), 4, 3, 2)


# ---------------------------------------------------------------- perception
def test_sensed_others_carry_the_configured_noise_and_metrics_the_truth():
    raw = PerceptionConfig(position_noise_m=30.0, track_window_s=0.0)
    sim = sim_of(n=8, envs=4, perception=raw)
    errs = []
    for _ in range(20):
        obs = sim.step(Zero().act(sim.obs)).obs
        act = sim.active
        errs.append((obs.sensed.others[..., :2] - sim.state[..., :2])[act])
        np.testing.assert_array_equal(obs.state, sim.state)  # own state: no nav error set
    e = np.concatenate(errs)
    assert abs(e.std() - 30.0) < 2.0 and abs(e.mean()) < 2.0
    rec, _ = run_episode(
        MERGE, Stack(Zero()), 8, EnvConfig(perception=PerceptionConfig(position_noise_m=300.0))
    )
    d, _, _ = pair_min_distance_m(rec)  # the record's separation is the true one
    np.testing.assert_allclose(
        np.nanmin(np.where(np.isinf(d), np.nan, d)),
        np.nanmin(np.where(rec.active, rec.min_dist_exact_m, np.nan)),
    )


def test_tracker_averages_the_noise_of_its_window_and_keeps_the_bias():
    """Over a 5 s window the tracked positions' noise falls by sqrt(5) (the receptions moved
    ahead along the measured velocities differ from the latest only by their noise, also
    while the aircraft turn and accelerate); a per-aircraft bias stays."""
    ctl = Constant(0.03, 0.4)

    def errors(**kw):
        sim = sim_of(n=8, envs=4, perception=PerceptionConfig(**kw))
        out = []
        for t in range(40):
            obs = sim.step(ctl.act(sim.obs)).obs
            if t >= 10:
                act = sim.active
                out.append((obs.sensed.others[..., :2] - sim.state[..., :2])[act])
        return np.concatenate(out)

    raw = errors(position_noise_m=30.0, track_window_s=0.0)
    tracked = errors(position_noise_m=30.0)  # the default window: 5 s
    assert abs(raw.std() - 30.0) < 2.0
    assert abs(tracked.std() - 30.0 / math.sqrt(5.0)) < 1.5 and abs(tracked.mean()) < 1.5
    biased = errors(position_noise_m=1e-9, position_bias_m=30.0)  # the bias alone
    assert abs(biased.std() - 30.0) < 8.0


def test_tracker_with_one_reception_is_the_raw_measurement():
    """A window of one step (or none) is the receptions as they are, bit for bit; without
    position noise the tracker does not act."""

    def sensed(**kw):
        sim = sim_of(n=6, envs=2, perception=PerceptionConfig(position_noise_m=25.0, **kw))
        out = []
        for _ in range(12):
            out.append(sim.step(Constant(0.02, 0.3).act(sim.obs)).obs.sensed.others.copy())
        return np.stack(out)

    np.testing.assert_array_equal(sensed(track_window_s=0.0), sensed(track_window_s=1.0))
    assert not np.array_equal(sensed(), sensed(track_window_s=0.0))
    assert PerceptionConfig(velocity_noise_mps=1.0).track_steps(1.0) == 1
    assert PerceptionConfig(position_noise_m=1.0).track_steps(1.0) == 5


def test_tracker_of_a_new_aircraft_uses_the_receptions_it_has():
    """An aircraft seen for fewer steps than the window is tracked over those steps only:
    in its first step in the air its track is its first reception (metered spawn, so
    aircraft enter during the episode)."""

    def metered(**kw):
        cfg = EnvConfig(episode_s=200.0, perception=PerceptionConfig(position_noise_m=30.0, **kw))
        return BatchedCorridorSim(MERGE, 6, 1, config=cfg, seed=3, autoreset=False)

    sim, raw = metered(track_window_s=8.0), metered(track_window_s=0.0)
    ctl = Zero()
    checked = 0
    for _ in range(120):
        was = sim.active.copy()
        obs, obs_raw = sim.step(ctl.act(sim.obs)).obs, raw.step(ctl.act(raw.obs)).obs
        new = sim.active & ~was
        np.testing.assert_array_equal(obs.sensed.others[new], obs_raw.sensed.others[new])
        older = sim.active & was
        if older.any():  # aircraft in the air for more than a step are tracked
            assert not np.array_equal(obs.sensed.others[older], obs_raw.sensed.others[older])
        checked += int(new.sum())
    assert checked >= 3


def test_navigation_error_moves_the_own_state_only():
    sim = sim_of(perception=PerceptionConfig(nav_position_noise_m=20.0))
    obs = sim.step(Zero().act(sim.obs)).obs
    act = sim.active
    diff = obs.state[..., :2] - sim.state[..., :2]
    assert (np.hypot(diff[..., 0], diff[..., 1])[act] > 0).all()
    np.testing.assert_array_equal(obs.sensed.others[act], sim.state[act])


def test_dropout_rate_and_one_draw_for_policy_and_filter():
    p = 0.3
    sim = sim_of(n=8, envs=8, perception=PerceptionConfig(dropout=p))
    seen = total = 0
    for _ in range(30):
        obs = sim.step(Zero().act(sim.obs)).obs
        s = obs.sensed
        own_idx, z, _ = sensed_pairs(
            obs.state, s.others, obs.active, s.visible, 3000.0**2, s.key, s.step, s.dropout
        )
        # the pairs the filter gets are exactly the observation's neighbours (K >= N - 1)
        flat = np.flatnonzero(obs.active.ravel())
        e_of, i_of = np.unravel_index(flat, obs.active.shape)
        filt = {
            (int(e_of[c]), int(i_of[c]), tuple(np.round(z[q, 4:6], 6)))
            for q, c in enumerate(own_idx)
        }
        pol = set()
        for e, i in zip(e_of, i_of, strict=True):
            for k in np.flatnonzero(obs.neighbor_mask[e, i]):
                j = obs.neighbor_index[e, i, k]
                pol.add((int(e), int(i), tuple(np.round(s.others[e, j, :2], 6))))
        if sim.config.max_neighbors >= sim.num_agents - 1:
            assert filt == pol
        d = np.hypot(
            obs.state[:, :, None, 0] - s.others[:, None, :, 0],
            obs.state[:, :, None, 1] - s.others[:, None, :, 1],
        )
        cand = obs.active[:, :, None] & s.visible[:, None, :] & (d <= 3000.0)
        cand &= ~np.eye(sim.num_agents, dtype=bool)[None]
        seen += len(own_idx)
        total += int(cand.sum())
    assert abs(1.0 - seen / total - p) < 0.05


@pytest.mark.parametrize("extrapolate", [False, True])
def test_sensing_delay_shows_the_ground_state_of_d_steps_ago(extrapolate):
    """Without time stamps the sensed states are those of 3 s ago; with them, moved
    ahead 3 s at their (then) velocity."""
    sim = sim_of(perception=PerceptionConfig(sensing_delay_s=3.0, extrapolate=extrapolate))
    ctl = Constant(0.02, 0.5)
    past = []
    for t in range(8):
        past.append(sim.state.copy())
        obs = sim.step(ctl.act(sim.obs)).obs
        if t >= 3:
            vis = obs.sensed.visible
            want = past[t - 2].copy()
            if extrapolate:
                v, th = want[..., 3], want[..., 2]
                want[..., 0] += 3.0 * v * np.cos(th)
                want[..., 1] += 3.0 * v * np.sin(th)
            np.testing.assert_allclose(obs.sensed.others[vis], want[vis], rtol=0, atol=1e-9)


# ---------------------------------------------------------------- wind
def test_wind_moves_aircraft_on_straight_ground_segments():
    w = WindConfig(speed_kt=20.0, from_deg=0.0)  # from the north: toward -y
    assert np.allclose(w.mean_mps(), [0.0, -20.0 * KT_TO_MPS])
    sim = sim_of(wind=w)
    s0 = sim.state.copy()
    obs = sim.step(Zero().act(sim.obs)).obs
    act = sim.active
    v, th = s0[..., 3], s0[..., 2]
    want_x = s0[..., 0] + v * np.cos(th)
    want_y = s0[..., 1] + v * np.sin(th) - 20.0 * KT_TO_MPS
    np.testing.assert_allclose(sim.state[..., 0][act], want_x[act])
    np.testing.assert_allclose(sim.state[..., 1][act], want_y[act])
    gx, gy = v * np.cos(th), v * np.sin(th) - 20.0 * KT_TO_MPS
    np.testing.assert_allclose(obs.state[..., 2][act], np.arctan2(gy, gx)[act])  # track
    np.testing.assert_allclose(obs.state[..., 3][act], np.hypot(gx, gy)[act])  # ground speed


def test_wind_spreads_draw_each_episode_its_own_mean_wind():
    keys = np.arange(4000, dtype=np.uint64)
    fixed = WindConfig(speed_kt=20.0, from_deg=90.0)
    np.testing.assert_array_equal(
        episode_mean_wind(fixed, keys[:3]), np.tile(fixed.mean_mps(), (3, 1))
    )
    w = WindConfig(speed_kt=10.0, speed_spread_kt=10.0, from_deg=0.0, from_deg_spread=180.0)
    m = episode_mean_wind(w, keys)
    speed = np.hypot(m[:, 0], m[:, 1]) / KT_TO_MPS
    assert speed.min() >= 0.0 and speed.max() <= 20.0 + 1e-9
    assert abs(speed.mean() - 10.0) < 0.5  # uniform on [0, 20] kt
    toward = np.degrees(np.arctan2(m[:, 0], m[:, 1]))  # bearing blown toward
    counts, _ = np.histogram(toward, bins=4, range=(-180, 180))
    assert counts.min() > 0.2 * len(keys)  # every direction
    narrow = episode_mean_wind(WindConfig(speed_kt=20.0, from_deg=0.0, from_deg_spread=30.0), keys)
    frm = np.degrees(np.arctan2(-narrow[:, 0], -narrow[:, 1]))
    assert np.abs(frm).max() <= 30.0 + 1e-9 and np.abs(frm).max() > 25.0
    sim = sim_of(envs=8, wind=w)
    assert len(np.unique(np.round(sim.wind_mps(), 9), axis=0)) == 8
    s0 = sim.state.copy()
    sim.step(Zero().act(sim.obs))
    act = sim.active
    drift = sim.state[..., :2] - s0[..., :2]
    drift[..., 0] -= s0[..., 3] * np.cos(s0[..., 2])
    drift[..., 1] -= s0[..., 3] * np.sin(s0[..., 2])
    want = np.broadcast_to(sim.wind_mps()[:, None, :], drift.shape)
    np.testing.assert_allclose(drift[act], want[act], atol=1e-9)


def test_noncooperative_episode_share_draws_which_episodes_have_them():
    keys = np.arange(2000, dtype=np.uint64)
    every, _ = draw_roles(keys, 5, 1, 0)
    np.testing.assert_array_equal(every, draw_roles(keys, 5, 1, 0, 1.0)[0])
    none, _ = draw_roles(keys, 5, 1, 0, 0.0)
    assert not none.any()
    some, faulty = draw_roles(keys, 5, 1, 2, 0.3)
    share = some.any(axis=1).mean()
    assert abs(share - 0.3) < 0.04
    assert (some.sum(axis=1) <= 1).all() and (faulty.sum(axis=1) == 2).all()
    assert not (some & faulty).any()
    np.testing.assert_array_equal(some, every & some.any(axis=1)[:, None])


def test_gusts_are_stationary_ornstein_uhlenbeck():
    cfg = WindConfig(gust_kt=10.0, gust_time_constant_s=5.0)
    key = np.arange(4000, dtype=np.uint64)
    g = initial_gust(cfg, key)
    series = [g]
    for k in range(30):
        g = next_gust(cfg, g, key, np.full(4000, k), 1.0)
        series.append(g)
    x = np.stack(series)[..., 0]
    sigma = 10.0 * KT_TO_MPS
    assert abs(x.std() / sigma - 1.0) < 0.05
    lag1 = np.mean(x[1:] * x[:-1]) / x.var()
    assert abs(lag1 - math.exp(-1.0 / 5.0)) < 0.03


def test_exact_separation_check_uses_ground_segments():
    cfg = EnvConfig(wind=WindConfig(speed_kt=30.0, gust_kt=5.0))
    rec, _ = run_episode(MERGE, Stack(RuleBasedController(cfg.dynamics)), 10, cfg, seed=2)
    d, i, j = pair_min_distance_m(rec)
    per_aircraft = np.full(rec.pos.shape[:2], np.inf)
    for a in range(rec.pos.shape[1]):
        mine = (i == a) | (j == a)
        per_aircraft[:, a] = d[:, mine].min(-1)
    m = rec.active
    np.testing.assert_allclose(per_aircraft[m], rec.min_dist_exact_m[m], rtol=1e-9)


# ---------------------------------------------------------------- actuation
def test_command_delay_acts_d_steps_late():
    sim = sim_of(n=2, actuation=ActuationConfig(command_delay_s=3.0))
    head = [sim.state[0, 0, 2]]
    for _ in range(6):
        sim.step(Constant(0.05, 0.0).act(sim.obs))
        head.append(sim.state[0, 0, 2])
    turn = np.diff(head)
    np.testing.assert_allclose(turn[:3], 0.0)
    np.testing.assert_allclose(turn[3:], 0.05)


def test_faulty_aircraft_fly_their_degraded_limits():
    act = ActuationConfig(faults=2, fault_turn_rate_fraction=0.4, fault_v_max_kt=100.0)
    sim = sim_of(n=6, envs=3, actuation=act)
    faulty = sim.faulty.copy()
    assert (faulty.sum(-1) == 2).all()
    h0 = sim.state[..., 2].copy()
    sim.step(Constant(1.0, 5.0).act(sim.obs))
    turn = (sim.state[..., 2] - h0)[sim.active]
    omega = sim.config.dynamics.omega_max_radps
    np.testing.assert_allclose(turn, np.where(faulty[sim.active], 0.4 * omega, omega))
    assert np.allclose(sim.obs.v_max_mps[faulty], 100.0 * KT_TO_MPS)  # declared
    assert np.allclose(sim.obs.sensed.limits[faulty][:, 0], 0.4 * omega)
    hidden = sim_of(n=6, actuation=ActuationConfig(faults=2, fault_declared=False))
    assert hidden.obs.sensed.limits is None
    assert np.allclose(hidden.obs.v_max_mps, hidden.config.dynamics.v_max_mps)


# ---------------------------------------------------------------- non-cooperative
@pytest.mark.parametrize("mode", ["straight", "frozen", "route"])
def test_noncooperative_aircraft_ignore_the_stack(mode):
    nc = NonCooperativeConfig(count=2, mode=mode, start_s=3.0)
    sim = sim_of(n=6, noncooperative=nc)
    speed = []
    for t in range(10):  # the stack turns left until 3 s, right after
        ctl = Constant(0.03 if t < 3 else -0.03, -0.5)
        s0 = sim.state.copy()
        sim.step(ctl.act(sim.obs))
        speed.append((s0, sim.state.copy()))
    who = sim.noncoop[0] & sim.active[0]
    late = [(a[0, who], b[0, who]) for a, b in speed[4:]]
    for a, b in late:
        dth = b[:, 2] - a[:, 2]
        dv = b[:, 3] - a[:, 3]
        if mode == "straight":
            np.testing.assert_allclose(dth, 0.0, atol=1e-12)
            np.testing.assert_allclose(dv, 0.0, atol=1e-12)
        elif mode == "frozen":  # the stack's command before 3 s, held
            np.testing.assert_allclose(dth, 0.03)
        else:  # accelerating on its route, not braking as told
            assert (dv > 0).all() or np.allclose(b[:, 3], sim.v_max[0, who])
    coop = ~sim.noncoop[0] & sim.active[0]
    a, b = speed[-1]
    np.testing.assert_allclose((b[0, coop, 2] - a[0, coop, 2]), -0.03)


def test_record_splits_cooperative_and_noncooperative_pairs():
    cfg = EnvConfig(noncooperative=NonCooperativeConfig(count=1, mode="straight"))
    rec, _ = run_episode(MERGE, Stack(RuleBasedController(cfg.dynamics)), 10, cfg, seed=4)
    assert rec.noncooperative.sum() == 1
    split = separation_by_cooperation(rec, cfg.separation_km)
    d, i, j = pair_min_distance_m(rec)
    nc = rec.noncooperative
    with_nc = nc[i] | nc[j]
    assert split["min_separation_coop_km"] == pytest.approx(d[:, ~with_nc].min() / 1000)
    assert split["min_separation_noncoop_km"] == pytest.approx(d[:, with_nc].min() / 1000)
    nominal = separation_by_cooperation(
        run_episode(MERGE, Stack(RuleBasedController()), 10, EnvConfig(), seed=4)[0], 0.15
    )
    assert math.isnan(nominal["min_separation_noncoop_km"])


# ---------------------------------------------------------------- hooks, determinism
def test_callback_sees_every_step_and_per_aircraft_filters():
    class Brake:
        def filter_world(self, state, active, nominal, v_max_mps, corridor=None, sensed=None):
            out = nominal.copy()
            out[..., 1] = -1.0
            info = {
                "intervened": active.copy(),
                "infeasible": np.zeros_like(active),
                "delta_omega": np.zeros(active.shape),
                "delta_a": np.where(active, -1.0 - nominal[..., 1], 0.0),
            }
            return out, info

    views = []
    stack = Stack(Constant(0.0, 1.0), Brake(), aircraft_filters={0: None})
    rec, log = run_episode(MERGE, stack, 4, EnvConfig(episode_s=30.0), callback=views.append)
    assert len(views) == rec.num_steps
    v = views[-1]
    assert v.command[0, 0, 1] == 1.0 and (v.command[0, 1:, 1] == -1.0).all()
    assert not v.filter_info["intervened"][0, 0]
    assert log.intervened < log.aircraft_steps  # aircraft 0 never counted
    both = Stack(Zero(), aircraft_policies={1: Constant(0.01, 0.0)})
    assert (both.propose(views[0].obs)[0, 1] == [0.01, 0.0]).all()


def test_off_nominal_episode_is_the_same_alone_and_in_a_batch():
    cfg = EnvConfig(
        perception=PerceptionConfig(
            position_noise_m=20.0, dropout=0.2, sensing_delay_s=1.0, track_window_s=3.0
        ),
        wind=WindConfig(speed_kt=10.0, gust_kt=3.0),
        actuation=ActuationConfig(command_delay_s=2.0, faults=1),
        noncooperative=NonCooperativeConfig(count=1),
        episode_s=120.0,
    )
    stack = Stack(RuleBasedController(cfg.dynamics))
    batch = run_episodes(MERGE, stack, 8, cfg, seeds=[5, 6, 7])
    alone = run_episode(MERGE, stack, 8, cfg, seed=6)
    np.testing.assert_array_equal(batch[1][0].pos, alone[0].pos)
    assert not np.array_equal(batch[0][0].pos[:20], batch[2][0].pos[:20])


def test_state_dict_resumes_an_off_nominal_world_exactly():
    parts = dict(
        perception=PerceptionConfig(
            position_noise_m=10.0, sensing_delay_s=2.0, track_window_s=3.0, dropout=0.3
        ),
        wind=WindConfig(gust_kt=4.0),
        actuation=ActuationConfig(command_delay_s=1.0),
    )
    ctl = RuleBasedController()
    a = sim_of(n=6, envs=2, **parts)
    for _ in range(15):
        a.step(ctl.act(a.obs))
    saved = a.state_dict()
    b = sim_of(n=6, envs=2, **parts)
    b.load_state_dict(saved)
    for _ in range(15):
        ra, rb = a.step(ctl.act(a.obs)), b.step(ctl.act(b.obs))
        np.testing.assert_array_equal(ra.obs.vector, rb.obs.vector)
        np.testing.assert_array_equal(ra.obs.sensed.recent, rb.obs.sensed.recent)
    np.testing.assert_array_equal(a.state, b.state)


@pytest.mark.parametrize(
    ("part", "field", "value", "match"),
    [
        (PerceptionConfig, "dropout", 1.0, "perception.dropout"),
        (PerceptionConfig, "sensing_delay_s", 0.5, "whole number of time steps"),
        (PerceptionConfig, "track_window_s", 2.5, "perception.track_window_s"),
        (PerceptionConfig, "track_window_s", -1.0, "perception.track_window_s"),
        (ActuationConfig, "faults", -1, "actuation.faults"),
        (NonCooperativeConfig, "mode", "erratic", "noncooperative.mode"),
        (NonCooperativeConfig, "detect_window_s", 2.5, "noncooperative.detect_window_s"),
        (NonCooperativeConfig, "detect_horizon_s", 0.0, "noncooperative.detect_horizon_s"),
        (PerceptionConfig, "coast_s", 0.5, "perception.coast_s"),
        (WindConfig, "gust_time_constant_s", 0.0, "wind.gust_time_constant_s"),
        (WindConfig, "speed_spread_kt", 5.0, "wind.speed_spread_kt"),
        (WindConfig, "from_deg_spread", 200.0, "wind.from_deg_spread"),
        (NonCooperativeConfig, "episode_share", 1.5, "noncooperative.episode_share"),
    ],
)
def test_bad_off_nominal_settings_name_the_field(part, field, value, match):
    name = {
        PerceptionConfig: "perception",
        ActuationConfig: "actuation",
        NonCooperativeConfig: "noncooperative",
        WindConfig: "wind",
    }[part]
    with pytest.raises(ConfigError, match=match):
        EnvConfig(**{name: part(**{field: value})}).validate()


def test_latency_compensation_reports_the_state_when_the_command_acts():
    act = ActuationConfig(command_delay_s=3.0)
    sim = sim_of(n=2, actuation=act)
    seen, truth = [], []
    for t in range(12):
        ctl = Constant(0.04 if t % 4 < 2 else -0.02, 0.3)
        seen.append(sim.obs.state.copy())
        sim.step(ctl.act(sim.obs))
        truth.append(sim.state.copy())
    # the observation at t shows the state at t + 3 (before the command issued at t acts)
    for t in range(3, 9):
        np.testing.assert_allclose(seen[t][0, 0], truth[t + 2][0, 0], rtol=1e-12)
    raw = sim_of(n=2, actuation=ActuationConfig(command_delay_s=3.0, delay_compensation=False))
    raw.step(Zero().act(raw.obs))
    np.testing.assert_array_equal(raw.obs.state, raw.state)


def _turning(t: int) -> Constant:
    """Commands that turn and change speed over time."""
    return Constant(0.04 if t % 4 < 2 else -0.03, 0.3 if t % 3 else -0.5)


def test_broadcast_intent_shows_each_neighbour_where_its_pending_commands_take_it():
    """Noise-free, the others in an aircraft's observation are where they will be when its
    command acts (their pending commands flown), as its own state is."""
    sim = sim_of(n=4, actuation=ActuationConfig(command_delay_s=3.0))
    seen, truth, active = [], [], []
    for t in range(14):
        seen.append(sim.obs.sensed.others.copy())
        active.append(sim.obs.active.copy())
        sim.step(_turning(t).act(sim.obs))
        truth.append(sim.state.copy())
    for t in range(3, 11):
        both = active[t] & active[t + 3]
        assert both.sum() >= 2
        np.testing.assert_allclose(seen[t][both], truth[t + 2][both], rtol=1e-12, atol=1e-9)
    off = sim_of(n=4, actuation=ActuationConfig(command_delay_s=3.0, broadcast_intent=False))
    for t in range(6):
        off.step(_turning(t).act(off.obs))
    now, got = off.state, off.obs.sensed.others  # in straight flight over the delay
    np.testing.assert_allclose(got[..., 0], now[..., 0] + 3.0 * now[..., 3] * np.cos(now[..., 2]))
    np.testing.assert_allclose(got[..., 2:], now[..., 2:])


def test_the_compensation_shows_the_leg_the_aircraft_will_be_on():
    """With commands 3 s late an aircraft that will have passed its corridor's exit when
    its command acts is observed on its next corridor, from 3 steps before the truth
    changes leg; otherwise on its current one."""
    sim = sim_of(n=3, actuation=ActuationConfig(command_delay_s=3.0))
    ctl = RuleBasedController(sim.config.dynamics)
    seen, legs, early = [], [], 0
    for _ in range(400):
        seen.append(sim.obs.corridor_entry[0].copy())
        legs.append(sim.leg[0].copy())
        if not sim.step(ctl.act(sim.obs)).info["active"].any() and sim.leg.any():
            break
    legs = np.array(legs)
    cidx = sim.route[0, np.arange(3)[None], legs]
    truth = sim.c_entry[0][cidx]
    for t in range(len(legs)):
        for i in np.flatnonzero(np.any(seen[t] != truth[t], axis=-1)):
            later = np.flatnonzero(legs[t:, i] > legs[t, i])
            assert later.size and later[0] <= 3, (t, i)  # the truth changes leg within 3 steps
            np.testing.assert_array_equal(seen[t][i], truth[t + later[0], i])
            early += 1
    assert early >= 3  # at least one transition seen ahead


def test_non_cooperative_aircraft_broadcast_no_intent():
    nc = NonCooperativeConfig(count=1, mode="route")
    sim = sim_of(n=4, actuation=ActuationConfig(command_delay_s=3.0), noncooperative=nc)
    for t in range(8):
        sim.step(_turning(t).act(sim.obs))
    assert sim.noncoop.sum() == 1
    sent = sim.intent[:, -1]
    np.testing.assert_array_equal(sent[sim.noncoop], 0.0)
    assert np.abs(sent[~sim.noncoop & sim.active]).max() > 0.1


def test_the_intent_received_is_the_one_sent_with_the_delayed_state():
    """With a sensing delay of 2 s the intent added is the one broadcast 2 steps ago."""
    act = ActuationConfig(command_delay_s=3.0)
    sim = sim_of(n=4, actuation=act, perception=PerceptionConfig(sensing_delay_s=2.0))
    sent = []
    for t in range(10):
        sim.step(_turning(t).act(sim.obs))
        sent.append(sim.intent[:, -1].copy())
    np.testing.assert_array_equal(sim.intent[:, 0], sent[-3])
    raw = sim_of(
        n=4,
        actuation=ActuationConfig(command_delay_s=3.0, broadcast_intent=False),
        perception=PerceptionConfig(sensing_delay_s=2.0),
    )
    for t in range(10):
        raw.step(_turning(t).act(raw.obs))
    vis = sim.obs.sensed.visible
    np.testing.assert_allclose(
        sim.obs.sensed.others[vis], raw.obs.sensed.others[vis] + sim.intent[:, 0][vis]
    )


# ---------------------------------------------------------------- coasting
def test_the_filter_view_keeps_the_receptions_of_the_last_steps():
    """``SensedWorld.recent[:, k - 1]`` is the others as sensed ``k`` steps before (the
    latest first), ``coast_s / dt`` of them, only with dropout."""
    sim = sim_of(n=6, envs=2, perception=PerceptionConfig(dropout=0.2, coast_s=3.0))
    seen = [sim.obs.sensed]
    for _ in range(6):
        seen.append(sim.step(Zero().act(sim.obs)).obs.sensed)
    now = seen[-1]
    assert now.recent.shape == (2, 3, 6, 4)
    for k in (1, 2, 3):
        np.testing.assert_array_equal(now.recent[:, k - 1], seen[-1 - k].others)
        np.testing.assert_array_equal(now.recent_visible[:, k - 1], seen[-1 - k].visible)
    assert sim_of(n=6, perception=PerceptionConfig(position_noise_m=5.0)).obs.sensed.recent is None


def _pattern_key(pattern, p=0.5, t=10, i=0, j=1):
    """A key whose dropout draws for (i, j) at steps t, t - 1, ... are ``pattern``
    (True: missed)."""
    for key in range(1, 100_000):
        k = np.array([key], dtype=np.uint64)
        got = [
            bool(uniform(k, CH_DROPOUT, np.array([t - a]), i, j)[0] < p)
            for a in range(len(pattern))
        ]
        if got == list(pattern):
            return key
    raise AssertionError("no key found")


def _two_aircraft_world(key, p=0.5, t=10, K=3, visible_now=True):
    own = np.array([[[0.0, 0.0, 0.0, 80.0], [900.0, 100.0, math.pi, 70.0]]])
    active = np.ones((1, 2), dtype=bool)
    recent = np.zeros((1, K, 2, 4))
    for k in range(1, K + 1):  # aircraft 1 k steps ago, as sensed then
        recent[0, k - 1, 1] = [900.0 + 70.0 * k, 100.0 + 2.0 * k, math.pi - 0.01 * k, 70.0 - k]
        recent[0, k - 1, 0] = own[0, 0]
    visible = np.array([[True, visible_now]])
    return own, active, SensedWorld(
        own, visible, np.array([key], dtype=np.uint64), np.array([t]), p,
        recent=recent, recent_visible=np.ones((1, K, 2), dtype=bool), dt_s=1.0,
    )  # fmt: skip


def test_a_missed_neighbour_is_coasted_from_its_latest_reception():
    """Missed now and one step ago, received two steps ago: aircraft 0's filter gets
    aircraft 1's state of two steps ago moved 2 s ahead along its velocity then, age 2."""
    key = _pattern_key([True, True, False])
    own, active, sensed = _two_aircraft_world(key)
    own_idx, z, nb, age = coasted_pairs(own, active, 6000.0**2, sensed)
    mine = own_idx == 0
    assert mine.sum() == 1 and nb[mine][0] == 1 and age[mine][0] == 2
    x, y, th, v = sensed.recent[0, 1, 1]
    np.testing.assert_allclose(
        z[mine][0, 4:8], [x + 2 * v * math.cos(th), y + 2 * v * math.sin(th), th, v]
    )
    np.testing.assert_array_equal(z[mine][0, 0:4], own[0, 0])
    # the same pair is not also a reception of this step
    got, _, _ = sensed_pairs(
        own, own, active, sensed.visible, 6000.0**2, sensed.key, sensed.step, 0.5
    )
    assert 0 not in got


@pytest.mark.parametrize(
    ("pattern", "visible_now"),
    [([False], True), ([True, True, True, True], True), ([True, False], False)],
    ids=["received now", "missed longer than the coasting time", "no longer in the air"],
)
def test_no_coasted_pair_without_a_recent_reception(pattern, visible_now):
    own, active, sensed = _two_aircraft_world(_pattern_key(pattern), visible_now=visible_now)
    own_idx, _, _, _ = coasted_pairs(own, active, 6000.0**2, sensed)
    assert 0 not in own_idx


def test_coasted_pairs_are_in_range_of_their_coasted_position():
    key = _pattern_key([True, False])
    own, active, sensed = _two_aircraft_world(key)
    x, y, th, v = sensed.recent[0, 0, 1]
    d = math.hypot(x + v * math.cos(th), y + v * math.sin(th))  # from aircraft 0 at (0, 0)
    assert 0 in coasted_pairs(own, active, (d + 1.0) ** 2, sensed)[0]
    assert 0 not in coasted_pairs(own, active, (d - 1.0) ** 2, sensed)[0]


# ---------------------------------------------------------------- non-yielding detection
def _head_on_history(theta_j, W=3, miss_m=50.0):
    """Aircraft 0 closing head-on on aircraft 1 (lateral offset ``miss_m``, 1 north of
    0), now and at the W steps before (latest first): aircraft 0 has turned away, south
    (its heading k steps ago 0.015 k - 0.05 rad), aircraft 1 flies the heading
    ``theta_j(k)`` at 90 m/s."""

    def world(k):
        return np.array(
            [
                [
                    [-1500.0 - 80.0 * k, 0.0, 0.015 * k - 0.05, 80.0],
                    [1500.0, miss_m, theta_j(k), 90.0],
                ]
            ]
        )

    others = world(0)
    recent = np.concatenate([world(k)[:, None] for k in range(1, W + 1)], axis=1)
    return others, np.ones((1, 2), dtype=bool), recent, np.ones((1, W, 2), dtype=bool)


@pytest.mark.parametrize(
    ("theta_j", "miss_m", "flagged"),
    [
        (lambda k: math.pi, 50.0, [False, True]),  # holds its velocity: flagged
        (lambda k: math.pi - 0.05 + 0.015 * k, 50.0, [False, False]),  # turns away: yields
        (lambda k: math.pi + 0.05 - 0.015 * k, 50.0, [False, True]),  # turns toward 0
        (lambda k: math.pi, 200.0, [False, False]),  # no conflict (miss above 150 m)
    ],
    ids=["holds", "turns away", "turns toward", "no conflict"],
)
def test_an_aircraft_that_does_not_ease_a_conflict_is_flagged(theta_j, miss_m, flagged):
    """Module docstring of :mod:`layered_atm.noncooperative`, "Detection": through W + 1
    steps of predicted conflict, the aircraft whose change of velocity did not raise the
    predicted miss is flagged; aircraft 0, which turned away, is not."""
    others, vis, recent, rvis = _head_on_history(theta_j, miss_m=miss_m)
    cfg = NonCooperativeConfig()
    got = non_yielding(others, vis, recent, rvis, cfg, 3, 150.0, 6000.0)
    assert got[0].tolist() == flagged
    assert not non_yielding(others, vis, recent, rvis, cfg, 0, 150.0, 6000.0).any()
    rvis[0, 2, 1] = False  # not seen over the whole window
    assert not non_yielding(others, vis, recent, rvis, cfg, 3, 150.0, 6000.0).any()


def test_an_undeclared_non_cooperative_aircraft_gets_flagged_in_flight():
    """On a merge with one non-cooperative aircraft at full speed and the CBF filter on
    (``closest_approach``, whose prediction is the detection's), the detection flags it
    more often than any other aircraft; a world without it flags almost no one."""
    from safety import CBFConfig, CBFFilter

    def flags(parts):
        cfg = EnvConfig(episode_s=400.0, **parts)
        seen = []
        stack = Stack(
            RuleBasedController(cfg.dynamics),
            CBFFilter(CBFConfig(dynamics=cfg.dynamics, barrier="closest_approach")),
        )

        def cb(v):
            seen.append(v.obs.sensed.flagged[0] & v.obs.active[0])

        record, _ = run_episode(MERGE, stack, 20, cfg, seed=4, callback=cb)
        return np.array(seen), record

    seen, record = flags({"noncooperative": NonCooperativeConfig(count=1)})
    nc = np.flatnonzero(record.noncooperative)[0]
    others = np.delete(seen, nc, axis=1)
    plain, _ = flags({"perception": PerceptionConfig(dropout=0.1)})
    # measured: the non-cooperative aircraft 25 steps, every other aircraft 8 together;
    # 2 of 5,520 aircraft-steps without it
    assert seen[:, nc].sum() > 2 * others.sum(axis=0).max()
    assert plain.mean() < 1e-3
