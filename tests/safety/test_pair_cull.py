"""The pair cull keeps every row that may remain, and the filter flies as without it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm import spatial_hash
from layered_atm.actuation import ActuationConfig
from layered_atm.city import CityConfig, city_network
from layered_atm.config import DynamicsConfig, EnvConfig
from layered_atm.network import load_network
from layered_atm.noncooperative import NonCooperativeConfig
from layered_atm.perception import PerceptionConfig, perceived_pairs
from layered_atm.rollout import run_episode
from layered_atm.stack import Stack
from safety import CBFConfig, CBFFilter
from safety.barriers import ROUTE_DIM
from safety.cbf_filter import input_box
from safety.pair_cull import CulledPairs


def scene(seed: int, n: int) -> np.ndarray:
    """``(1, n, 4)`` states: streams in trail (equal headings, equal or near speeds),
    head-on and crossing pairs, within a few km."""
    rng = np.random.default_rng(seed)
    state = np.empty((1, n, 4))
    state[0, :, 0:2] = rng.uniform(0.0, 6000.0, (n, 2))
    state[0, :, 2] = rng.choice([0.0, np.pi, 0.5 * np.pi, 0.3], n) + rng.normal(0.0, 0.02, n)
    state[0, :, 3] = rng.choice([50.0, 70.0, 90.0], n) + rng.normal(0.0, 0.5, n)
    trail = n // 3  # one stream: same heading and speed, 400-1500 m apart
    state[0, :trail, 0] = np.cumsum(rng.uniform(400.0, 1500.0, trail))
    state[0, :trail, 1] = 3000.0
    state[0, :trail, 2] = 0.0
    state[0, :trail, 3] = 70.0
    return state


def routes_of(state: np.ndarray, seed: int) -> np.ndarray:
    """``(n, ROUTE_DIM)`` routes for the aircraft of ``scene``: each on a corridor along
    its heading that it entered 0.2-2 km back and leaves 0.3-3 km ahead, the next one
    bending by 15-90 degrees either way (a fifth straight on, a fifth not on a route)."""
    rng = np.random.default_rng(50 + seed)
    p, th = state[0, :, 0:2], state[0, :, 2] + rng.normal(0.0, 0.05, state.shape[1])
    n = th.size
    a = np.stack((np.cos(th), np.sin(th)), axis=1)
    entry = p - rng.uniform(200.0, 2000.0, (n, 1)) * a
    length = np.linalg.norm(p - entry, axis=1) + rng.uniform(300.0, 3000.0, n)
    bend = rng.choice([-1.0, 1.0], n) * rng.uniform(np.radians(15), np.radians(90), n)
    bend[rng.uniform(size=n) < 0.2] = 0.0
    a2 = np.stack((np.cos(th + bend), np.sin(th + bend)), axis=1)
    out = np.empty((n, ROUTE_DIM))
    out[:, 0] = rng.uniform(size=n) > 0.2
    out[:, 1:3], out[:, 3:5], out[:, 5] = entry, a, length
    out[:, 6:8], out[:, 8:10] = entry + length[:, None] * a, a2
    return out


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("profile", ["paper", "authors_code"])
@pytest.mark.parametrize("barrier", ["closest_approach", "turn_aware"])
def test_cull_keeps_every_row_that_remains(seed, profile, barrier):
    """Against casadi's terms: every pair whose row is not redundant at u_bar is kept,
    the redundant ones are (mostly) dropped, and h_min is the casadi minimum; for
    ``turn_aware`` with routes that turn within the look-ahead."""
    dyn = DynamicsConfig.from_profile(profile)
    filt = CBFFilter(CBFConfig(dynamics=dyn, barrier=barrier))
    state = scene(seed, 80)
    active = np.ones((1, 80), dtype=bool)
    routes = routes_of(state, seed) if barrier == "turn_aware" else None
    rng = np.random.default_rng(100 + seed)
    own = state[0]
    lo, hi = input_box(own, dyn, np.full(80, dyn.v_max_mps))
    u_bar = lo + rng.uniform(0.0, 1.0, (80, 2)) * (hi - lo)
    u_bar[::5] = np.clip(0.0, lo[::5], hi[::5])
    r2 = filt.config.sensing_range_m**2
    own_idx, z, nb = perceived_pairs(state, active, r2)
    z[:, 8:10] = u_bar[own_idx]
    if routes is not None:
        z = np.concatenate((z, routes[own_idx], routes[nb]), axis=1)
    t = filt.model.evaluate_pairs(z, filt.params)
    share = filt.config.responsibility
    ub = u_bar[own_idx]
    lb = t[:, 3] * ub[:, 0] + t[:, 4] * ub[:, 1] - t[:, 2] - share * t[:, 1]
    low = np.minimum(t[:, 3] * lo[own_idx, 0], t[:, 3] * hi[own_idx, 0]) + np.minimum(
        t[:, 4] * lo[own_idx, 1], t[:, 4] * hi[own_idx, 1]
    )
    remains = low < lb
    pairs = CulledPairs(state, active, r2, None, share, filt.params, routes)
    k_own, k_z, k_share, h_min, n_sensed, _ = pairs.at(u_bar, lo, hi, np.ones(80, dtype=bool))
    assert n_sensed == own_idx.size
    # the kept pairs, matched by (own, neighbour state)
    kept = np.zeros(own_idx.size, dtype=bool)
    for o, row in zip(k_own, k_z):
        hit = np.flatnonzero((own_idx == o) & (z[:, 4:8] == row[4:8]).all(1))
        assert hit.size == 1
        kept[hit[0]] = True
        np.testing.assert_array_equal(row[10:], z[hit[0], 10:])  # the routes, if any
    assert remains.any()
    assert (kept | ~remains).all()
    assert kept.sum() < 0.5 * own_idx.size
    np.testing.assert_array_equal(k_share, share)
    ref = np.full(80, np.inf)
    np.minimum.at(ref, own_idx, t[:, 0])
    np.testing.assert_allclose(h_min, ref, rtol=1e-12, atol=1e-12)
    all_own, all_z, _, _ = pairs.all_of(np.ones(80, dtype=bool))
    np.testing.assert_array_equal(all_own, own_idx)
    np.testing.assert_array_equal(all_z[:, :8], z[:, :8])
    if routes is not None:  # the routes turn the paths: turn_aware is not closest_approach here
        straight = CBFFilter(
            CBFConfig(dynamics=dyn, barrier="closest_approach")
        ).model.evaluate_pairs(z[:, :10], filt.params)
        assert (np.abs(straight[:, 0] - t[:, 0]) > 1e-3).mean() > 0.1
        np.testing.assert_array_equal(all_z[:, 10:], z[:, 10:])


def flown(network, cfg: EnvConfig, cull: bool, n: int, seed: int, barrier: str) -> dict:
    """The episode record and every step's filter record, rule-based controller + CBF."""
    dyn = cfg.dynamics
    filt = CBFFilter(CBFConfig(dynamics=dyn, pair_cull=cull, barrier=barrier))
    steps: list[dict] = []

    def keep(view) -> None:  # noqa: ANN001
        steps.append({"command": view.command, **view.filter_info})

    rec, log = run_episode(
        network, Stack(RuleBasedController(dyn), filt), n, config=cfg, seed=seed, callback=keep
    )
    out = {f.name: getattr(rec, f.name) for f in dataclasses.fields(rec)}
    out.update(dataclasses.asdict(log))
    for t, record in enumerate(steps):
        for k, v in record.items():
            out[f"{k}{t}"] = v
    return out


CASES = [
    ("merge", 0, {"metering_interval_s": 8.0}),  # twice the demand: infeasible QPs
    ("combined", 1, {}),
    ("combined", 2, {"perception": PerceptionConfig(position_noise_m=30.0, dropout=0.2)}),
    ("double_merge", 3, {"noncooperative": NonCooperativeConfig(count=2, declared=True)}),
    ("lattice", 4, {"spawn": "queue"}),
    ("merge", 5, {"actuation": ActuationConfig(command_delay_s=2.0, faults=3)}),
]


@pytest.mark.parametrize("barrier", ["closest_approach", "turn_aware"])
@pytest.mark.parametrize("name,seed,extra", CASES)
def test_whole_episodes_match_the_uncut_pair_list(monkeypatch, name, seed, extra, barrier):
    """Same commands, filter records (h_min to rounding) and episode records, step by
    step, with and without the cull; the lattice episode uses the spatial hash."""
    if name == "lattice":
        monkeypatch.setattr(spatial_hash, "GRID_MIN_AIRCRAFT", 0)
        network = city_network(CityConfig(rows=2, cols=2, lanes=2, block_km=3.0), name="lattice")
    else:
        network = load_network(name)
    cfg = dataclasses.replace(
        EnvConfig(dynamics=DynamicsConfig.from_profile("paper"), episode_s=300.0), **extra
    )
    n = 60 if name == "lattice" else 30
    cut = flown(network, cfg, True, n, seed, barrier)
    ref = flown(network, cfg, False, n, seed, barrier)
    assert cut.keys() == ref.keys()
    assert sum(ref[k].sum() for k in ref if k.startswith("infeasible") and k != "infeasible")
    for k in cut:
        if k.startswith("h_min"):
            np.testing.assert_allclose(cut[k], ref[k], rtol=1e-12, atol=1e-12, err_msg=k)
        else:
            np.testing.assert_array_equal(cut[k], ref[k], err_msg=k)


DEGENERATE = {
    "coincident": [[0.0, 0.0, 0.3, 60.0], [0.0, 0.0, 0.3, 60.0]],
    "head-on": [[0.0, 0.0, 0.0, 60.0], [2000.0, 0.0, np.pi, 60.0]],
    "trail, equal speeds": [[0.0, 0.0, 0.0, 60.0], [300.0, 0.0, 0.0, 60.0]],
    "abeam": [[0.0, 0.0, 0.5, 70.0], [0.0, 140.0, 0.5, 70.0]],
    "diverging": [[0.0, 0.0, 0.0, 60.0], [100.0, 0.0, 0.0, 80.0]],
}


@pytest.mark.parametrize("barrier", ["closest_approach", "turn_aware"])
@pytest.mark.parametrize("name", sorted(DEGENERATE))
def test_degenerate_scenes_filter_alike(name, barrier):
    """Coincident, exactly symmetric and unclosing pairs (t at the clip's kinks)."""
    dyn = DynamicsConfig.from_profile("paper")
    state = np.array([DEGENERATE[name]])
    active = np.ones((1, 2), dtype=bool)
    out = []
    for cull in (True, False):
        filt = CBFFilter(CBFConfig(dynamics=dyn, pair_cull=cull, barrier=barrier))
        for nominal in ([0.0, 0.0], [0.05, 1.5], [-0.07, -1.0]):
            out.append(
                filt.filter_world(state, active, np.full((1, 2, 2), nominal), np.full((1, 2), 90.0))
            )
    for (safe, info), (safe_ref, info_ref) in zip(out[:3], out[3:]):
        np.testing.assert_array_equal(safe, safe_ref)
        for k in info:
            np.testing.assert_allclose(info[k], info_ref[k], rtol=1e-12, atol=1e-12, err_msg=k)


@pytest.mark.parametrize("barrier", ["closest_approach", "turn_aware"])
@pytest.mark.parametrize("keep_all", [False, True])
def test_the_multicore_scan_gives_the_one_core_pairs(keep_all, barrier):
    """An episode with at least PARALLEL_MIN_AIRCRAFT selected aircraft is scanned on all
    cores, and aircraft with more than PARALLEL_KEEP kept pairs again on one; its pairs,
    h_min and count equal those of the one-core scan of the same aircraft (two calls
    below the threshold, their results in order)."""
    from safety.pair_cull import PARALLEL_KEEP, PARALLEL_MIN_AIRCRAFT

    n = PARALLEL_MIN_AIRCRAFT + 100
    dyn = DynamicsConfig.from_profile("paper")
    filt = CBFFilter(CBFConfig(dynamics=dyn, barrier=barrier))
    state = scene(7, n)
    state[0, :, 0:2] *= 2.0  # 12 km square: dense enough for > PARALLEL_KEEP kept pairs
    active = np.ones((1, n), dtype=bool)
    own = state[0]
    lo, hi = input_box(own, dyn, np.full(n, dyn.v_max_mps))
    u_bar = lo + np.random.default_rng(8).uniform(0.0, 1.0, (n, 2)) * (hi - lo)
    routes = routes_of(state, 7) if barrier == "turn_aware" else None
    r2 = filt.config.sensing_range_m**2
    pairs = CulledPairs(state, active, r2, None, 0.5, filt.params, routes)
    every = np.ones(n, dtype=bool)
    parts = [np.arange(n) < n // 2, np.arange(n) >= n // 2]
    assert all(p.sum() < PARALLEL_MIN_AIRCRAFT for p in parts)
    whole = pairs._pairs(u_bar, lo, hi, every, keep_all)
    halves = [pairs._pairs(u_bar, lo, hi, p, keep_all) for p in parts]
    for k in range(3):  # own index, pair states, share
        np.testing.assert_array_equal(whole[k], np.concatenate([h[k] for h in halves]))
    np.testing.assert_array_equal(whole[3], np.where(parts[0], halves[0][3], halves[1][3]))
    assert whole[4] == halves[0][4] + halves[1][4]
    if keep_all:  # aircraft with more pairs than the buffer: scanned again on one core
        assert np.bincount(whole[0], minlength=n).max() > PARALLEL_KEEP
