"""Safety-filter timing: microseconds per aircraft-step, 40 aircraft in a dense merge.

Two streams of aircraft (1.2 km in trail, 150 kt) converge at 60 degrees on a junction and
continue on one leg; nominal = fly to the junction, then along the leg. The scene is
advanced with the fast filter in the loop; at every recorded step the same filter call
(pair terms + QP + bookkeeping) is timed with the fast solver and with the cvxpy
reference solver, side by side.

    python benchmarks/bench_safety_filter.py [--aircraft 40] [--steps 30] [--barrier ...]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics, wrap_angle
from layered_atm.units import KT_TO_MPS
from safety import CBFConfig, CBFFilter


def dense_merge(n: int, spacing_m: float = 1200.0, speed_kt: float = 150.0) -> np.ndarray:
    v = speed_kt * KT_TO_MPS
    states = []
    for k in range(n):
        side = 1 if k % 2 else -1
        ang = math.pi + side * math.radians(30)
        dist = 800.0 + spacing_m * (k // 2) + (0.15 * spacing_m if side > 0 else 0.0)
        p = dist * np.array([math.cos(ang), math.sin(ang)])
        states.append([p[0], p[1], ang + math.pi, v])
    return np.array(states)


def merge_nominal(state: np.ndarray, dyn: DynamicsConfig) -> np.ndarray:
    rel = -state[:, :2]
    desired = np.where(rel[:, 0] > 50.0, np.arctan2(rel[:, 1], rel[:, 0]), 0.0)
    omega = np.clip(0.5 * wrap_angle(desired - state[:, 2]), -dyn.omega_max_radps,
                    dyn.omega_max_radps)
    return np.stack((omega, np.zeros(len(state))), axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aircraft", type=int, default=40)
    ap.add_argument("--steps", type=int, default=30, help="recorded steps")
    ap.add_argument("--warmup", type=int, default=15, help="steps before recording")
    ap.add_argument("--repeat", type=int, default=5, help="fast-path repetitions per step")
    ap.add_argument("--barrier", default="closest_approach")
    ap.add_argument("--profile", default="paper")
    args = ap.parse_args()

    dyn = DynamicsConfig.from_profile(args.profile)
    fast = CBFFilter(CBFConfig(dynamics=dyn, barrier=args.barrier))
    ref = CBFFilter(CBFConfig(dynamics=dyn, barrier=args.barrier, solver="cvxpy"))
    n = args.aircraft
    state = dense_merge(n)
    active = np.ones((1, n), dtype=bool)
    vmax = np.full((1, n), dyn.v_max_mps)
    t_fast, t_ref, n_int, n_pairs, max_diff = [], [], 0, 0, 0.0
    for k in range(args.warmup + args.steps):
        nom = merge_nominal(state, dyn)[None]
        safe, info = fast.filter_world(state[None], active, nom, vmax)
        if k >= args.warmup:
            t0 = time.perf_counter()
            for _ in range(args.repeat):
                fast.filter_world(state[None], active, nom, vmax)
            t_fast.append((time.perf_counter() - t0) / args.repeat)
            t0 = time.perf_counter()
            safe_ref, _ = ref.filter_world(state[None], active, nom, vmax)
            t_ref.append(time.perf_counter() - t0)
            max_diff = max(max_diff, float(np.abs(safe_ref - safe).max()))
            n_int += int(info["intervened"].sum())
            d = np.hypot(*(state[:, None, :2] - state[None, :, :2]).transpose(2, 0, 1))
            n_pairs += int((d < fast.config.sensing_range_m).sum() - n)
        state = step_dynamics(state, safe[0], dyn, vmax[0])
    us_fast = 1e6 * float(np.median(t_fast)) / n
    us_ref = 1e6 * float(np.median(t_ref)) / n
    rs = ref._reference
    print(f"dense merge, {n} aircraft, barrier={args.barrier}, profile={args.profile}, "
          f"{args.steps} steps")
    print(f"  directed neighbour pairs in range per step: {n_pairs / args.steps:.0f}; "
          f"aircraft intervened per step: {n_int / args.steps:.1f}")
    print(f"  pair-term backend: {fast.model.backend}")
    print(f"  {'path':<22}{'us / aircraft-step':>20}{'ms / step':>12}")
    print(f"  {'fast (exact batched)':<22}{us_fast:>20.1f}{us_fast * n / 1e3:>12.3f}")
    print(f"  {'cvxpy reference':<22}{us_ref:>20.1f}{us_ref * n / 1e3:>12.3f}")
    print(f"  ratio reference / fast: {us_ref / us_fast:.0f}x; max |fast - reference| command "
          f"difference {max_diff:.2e}")
    if rs is not None:
        print(f"  reference solves: OSQP {rs.n_osqp}, Clarabel re-solves {rs.n_fallback}")


if __name__ == "__main__":
    main()
