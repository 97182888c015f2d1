"""The spatial hash gives the all-pairs results bit for bit: kernels and whole episodes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm import spatial_hash
from layered_atm.city import CityConfig, city_network
from layered_atm.config import EnvConfig
from layered_atm.kernels import neighbor_kernel, pair_kernel
from layered_atm.network import load_network
from layered_atm.perception import PerceptionConfig, _sensed_pairs, pairs_within
from layered_atm.rollout import run_episode
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import Stack

ALL_PAIRS = 10**9  # GRID_MIN_AIRCRAFT above any count: the all-pairs loops


def traffic(seed: int, E: int, N: int, size_m: float) -> tuple[np.ndarray, ...]:
    """Random positions (a quarter of them on a 100 m lattice, for exact ties), moves and
    velocities, and an activity mask."""
    rng = np.random.default_rng(seed)
    pos0 = rng.uniform(0.0, size_m, (E, N, 2))
    pos0[:, : N // 4] = np.round(pos0[:, : N // 4] / 100.0) * 100.0
    pos1 = pos0 + rng.normal(0.0, 60.0, (E, N, 2))
    vel = rng.normal(0.0, 50.0, (E, N, 2))
    act = rng.random((E, N)) < 0.8
    return pos0, pos1, vel, act


CASES = [(0, 2, 60, 3000.0), (1, 1, 500, 20000.0), (2, 3, 300, 1500.0), (3, 1, 40, 1e6)]


@pytest.mark.parametrize("seed,E,N,size_m", CASES)
def test_kernels_match_the_all_pairs_loops(seed, E, N, size_m):
    pos0, pos1, vel, act = traffic(seed, E, N, size_m)
    grid = pair_kernel(pos0, pos1, vel, act, 150.0, 300.0, 1.0, 0)
    ref = pair_kernel(pos0, pos1, vel, act, 150.0, 300.0, 1.0, ALL_PAIRS)
    for a, b in zip(grid, ref):
        np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(seed)
    kin = np.concatenate([pos1, vel], -1)
    others = kin + rng.normal(0.0, 200.0, kin.shape)  # sensed others differ from own states
    visible = act.copy()
    visible[:, ::7] = ~visible[:, ::7]
    heading = rng.uniform(-np.pi, np.pi, (E, N))
    key, step = np.arange(E, dtype=np.uint64), np.arange(E, dtype=np.int64)
    fill = np.array([-3000.0, 0.0, 0.0, 0.0, 3000.0])
    out = []
    for grid_min in (0, ALL_PAIRS):
        vec = np.zeros((E, N, 20), dtype=np.float32)
        res = neighbor_kernel(
            kin, others, heading, act, visible, 6, 3000.0, fill, np.ones(5), vec,
            np.arange(6, dtype=np.int64), key, step, 0.3, grid_min,
        )  # fmt: skip
        out.append((*res, vec))
    for a, b in zip(*out):
        np.testing.assert_array_equal(a, b)
    state = np.concatenate([pos1, rng.normal(size=(E, N, 2))], -1)
    for p in (0.0, 0.3):
        pairs = [
            _sensed_pairs(state, state + 1.0, act, visible, 6000.0**2, key, step, p, g)
            for g in (0, ALL_PAIRS)
        ]
        for a, b in zip(*pairs):
            np.testing.assert_array_equal(a, b)
    for p in (0.0, 0.3):  # the all-pairs kernel (no grid code) against the grid
        grid, plain = (
            pairs_within(state, state + 1.0, act, visible, 6000.0**2, key, step, p, g)
            for g in (0, 10**9)
        )
        for a, b in zip(grid, plain):
            np.testing.assert_array_equal(a, b)


def lattice():
    return city_network(CityConfig(rows=2, cols=2, lanes=2, block_km=3.0), name="lattice")


def flown(monkeypatch, grid_min: int, network, seed: int, cfg: EnvConfig) -> dict:
    """The episode record and a batched simulator's observations, rewards and infos."""
    monkeypatch.setattr(spatial_hash, "GRID_MIN_AIRCRAFT", grid_min)
    ctl = RuleBasedController(cfg.dynamics)
    rec, _ = run_episode(network, Stack(ctl), 16, config=cfg, seed=seed)
    out = {f.name: getattr(rec, f.name) for f in dataclasses.fields(rec)}
    sim = BatchedCorridorSim(network, 16, 2, config=cfg, seed=seed)
    obs = sim.reset(seed)
    for t in range(60):
        res = sim.step(ctl.act(obs))
        obs = res.obs
        out[f"reward{t}"] = res.reward
        out[f"vector{t}"] = obs.vector
        out[f"neighbors{t}"] = obs.neighbors
        out[f"index{t}"] = obs.neighbor_index
        out[f"mind{t}"] = res.info["min_dist_sampled_m"]
        for k, v in res.reward_terms.items():
            out[f"{k}{t}"] = v
    return out


@pytest.mark.parametrize("name", ["merge", "combined", "lattice"])
@pytest.mark.parametrize("seed", [0, 1])
def test_whole_episodes_match_the_all_pairs_version(monkeypatch, name, seed):
    network = lattice() if name == "lattice" else load_network(name)
    cfg = EnvConfig(episode_s=150.0, spawn="queue" if name == "lattice" else "metered")
    if seed == 1:  # the off-nominal perception: dropout, noise and sensed neighbours
        cfg = dataclasses.replace(
            cfg, perception=PerceptionConfig(position_noise_m=20.0, dropout=0.2)
        )
    grid = flown(monkeypatch, 0, network, seed, cfg)
    ref = flown(monkeypatch, ALL_PAIRS, network, seed, cfg)
    assert grid.keys() == ref.keys()
    for k in grid:
        np.testing.assert_array_equal(grid[k], ref[k], err_msg=k)


@pytest.mark.parametrize("hx,hy,nx,ny", [(0, 0, 1, 1), (2, 3, 5, 7), (0, 6, 3, 7), (9, 9, 10, 10)])
def test_ring_cells_are_the_cells_at_chebyshev_distance_k(hx, hy, nx, ny):
    for k in range(0, 12):
        size = spatial_hash.ring_size(k)
        got = [spatial_hash.ring_cell(m, k, hx, hy, nx, ny) for m in range(size)]
        inside = [b for b in got if b >= 0]
        want = sorted(
            cx * ny + cy
            for cx in range(nx)
            for cy in range(ny)
            if max(abs(cx - hx), abs(cy - hy)) == k
        )
        assert sorted(inside) == want and len(set(inside)) == len(inside)
