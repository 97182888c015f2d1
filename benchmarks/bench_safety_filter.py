"""Safety-filter timing: microseconds per aircraft-step, 40 aircraft, fast vs cvxpy.

Scenes, each advanced with the fast filter in the loop; at every recorded step the same
filter call (pair terms + QP + bookkeeping) is timed with the fast solver (median of
``--repeat`` calls) and with the cvxpy reference solver, side by side:

* ``merge`` (light): two streams of aircraft (1.2 km in trail, 150 kt) converge at 60
  degrees on a junction and continue on one leg; nominal = fly to the junction, then
  along the leg (a few aircraft modified per step);
* ``dense-mc``: the Monte-Carlo scene of ``bench_safety_montecarlo.py`` (40 aircraft in
  an 8 km square, random piecewise-constant nominal commands over the full actuator range;
  70-100 % of the aircraft modified per step), for both dynamics profiles.

    python benchmarks/bench_safety_filter.py [--aircraft 40] [--steps 30] [--barrier ...]
        [--scenes merge dense-mc] [--profiles paper authors_code]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from bench_safety_montecarlo import nominal_fn, safe_start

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
    omega = np.clip(
        0.5 * wrap_angle(desired - state[:, 2]), -dyn.omega_max_radps, dyn.omega_max_radps
    )
    return np.stack((omega, np.zeros(len(state))), axis=1)


def merge_scene(n: int, dyn: DynamicsConfig):
    state = dense_merge(n)
    return state, lambda s, t: merge_nominal(s, dyn)


def montecarlo_scene(n: int, dyn: DynamicsConfig, seed: int = 0):
    rng = np.random.default_rng(1000 * seed + 7)
    state = safe_start(rng, n, dyn, 8000.0, 600.0, CBFConfig(dynamics=dyn))
    return state, nominal_fn("random", dyn, np.random.default_rng(seed), n)


def bench(scene: str, profile: str, args: argparse.Namespace) -> dict:
    dyn = DynamicsConfig.from_profile(profile)
    fast = CBFFilter(CBFConfig(dynamics=dyn, barrier=args.barrier))
    ref = CBFFilter(CBFConfig(dynamics=dyn, barrier=args.barrier, solver="cvxpy"))
    n = args.aircraft
    state, nominal = (merge_scene if scene == "merge" else montecarlo_scene)(n, dyn)
    active = np.ones((1, n), dtype=bool)
    vmax = np.full((1, n), dyn.v_max_mps)
    t_fast, t_ref, n_int, n_pairs, max_diff = [], [], 0, 0, 0.0
    for k in range(args.warmup + args.steps):
        nom = nominal(state, k)[None]
        safe, info = fast.filter_world(state[None], active, nom, vmax)
        if k >= args.warmup:
            reps = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                fast.filter_world(state[None], active, nom, vmax)
                reps.append(time.perf_counter() - t0)
            t_fast.append(float(np.median(reps)))
            t0 = time.perf_counter()
            safe_ref, _ = ref.filter_world(state[None], active, nom, vmax)
            t_ref.append(time.perf_counter() - t0)
            max_diff = max(max_diff, float(np.abs(safe_ref - safe).max()))
            n_int += int(info["intervened"].sum())
            d = np.hypot(*(state[:, None, :2] - state[None, :, :2]).transpose(2, 0, 1))
            n_pairs += int((d < fast.config.sensing_range_m).sum() - n)
        state = step_dynamics(state, safe[0], dyn, vmax[0])
    rs = ref._reference
    return {
        "scene": scene,
        "profile": profile,
        "backend": fast.model.backend,
        "pairs": n_pairs / args.steps,
        "intervened": n_int / args.steps,
        "us_fast": 1e6 * float(np.median(t_fast)) / n,
        "us_ref": 1e6 * float(np.median(t_ref)) / n,
        "max_diff": max_diff,
        "osqp": rs.n_osqp if rs else 0,
        "clarabel": rs.n_fallback if rs else 0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aircraft", type=int, default=40)
    ap.add_argument("--steps", type=int, default=30, help="recorded steps")
    ap.add_argument("--warmup", type=int, default=15, help="steps before recording")
    ap.add_argument("--repeat", type=int, default=5, help="fast-path repetitions per step")
    ap.add_argument(
        "--barrier", default=None, help="the filter's barrier (default: each profile's)"
    )
    ap.add_argument(
        "--scenes", nargs="+", default=["merge", "dense-mc"], choices=("merge", "dense-mc")
    )
    ap.add_argument(
        "--profiles",
        nargs="+",
        default=["paper", "authors_code"],
        choices=("paper", "authors_code"),
    )
    args = ap.parse_args()
    n = args.aircraft
    rows = [bench(scene, prof, args) for scene in args.scenes for prof in args.profiles]
    print(
        f"safety filter, {n} aircraft, barrier={args.barrier or 'the profile default'}, "
        f"{args.steps} recorded steps, "
        f"pair-term backend: {rows[0]['backend']}"
    )
    print(
        f"  {'scene':<10}{'profile':<14}{'pairs':>7}{'modif.':>8}{'fast us/ac':>12}"
        f"{'fast ms/st':>12}{'cvxpy us/ac':>13}{'cvxpy ms/st':>13}{'ratio':>7}{'max |diff|':>12}"
    )
    for r in rows:
        print(
            f"  {r['scene']:<10}{r['profile']:<14}{r['pairs']:>7.0f}{r['intervened']:>8.1f}"
            f"{r['us_fast']:>12.1f}{r['us_fast'] * n / 1e3:>12.3f}{r['us_ref']:>13.1f}"
            f"{r['us_ref'] * n / 1e3:>13.2f}{r['us_ref'] / r['us_fast']:>6.0f}x"
            f"{r['max_diff']:>12.2e}"
        )
    print(
        "  (pairs: directed neighbour pairs in range per step; modif.: aircraft modified per "
        "step; reference solves: OSQP "
        f"{sum(r['osqp'] for r in rows)}, Clarabel re-solves {sum(r['clarabel'] for r in rows)})"
    )


if __name__ == "__main__":
    main()
