"""Monte-Carlo regression of the safety filter: 40 aircraft, random / adversarial nominals.

Safe starts: aircraft placed uniformly in a square (side ``--area-km``) with every pair at
least ``--min-start-km`` apart and no pair predicted to pass within 0.15 km inside the
filter's look-ahead (h >= 0 for the closest-approach barrier). Nominal commands:

* ``random``: piecewise-constant random (omega, a) over the full actuator range, redrawn
  every 5-15 s, plus a weak pull towards the square's centre so that density stays high;
* ``adversarial``: each aircraft turns at full rate towards its nearest neighbour and
  accelerates (a pursuit that loses separation without the filter).

For each nominal mode and for no filter / each of the CBF filter's barriers
(``closest_approach``, ``hocbf_distance``, ``route``, ``turn_aware``: no corridors here,
so ``route`` and ``turn_aware`` predict straight flight; each with the profile's evasion
rule and trigger) /
``closest+bearing`` and ``closest+predictive`` (``closest_approach`` with that evasion
where the QP is infeasible, ``CBFConfig(evasion=...)``) / ``closest+condition`` and
``closest+safe_set`` (the evasion wherever the QP's command violates a barrier condition,
or only where it would also leave the safe set, ``CBFConfig(evade_trigger=...)``; the
defaults per profile: ``auto`` and ``safe_set`` under ``paper``, ``bearing`` and
``condition`` under ``authors_code``) / ``closest+bearing+condition`` (both) /
``closest+gamma1`` and ``closest+gamma06`` (``CBFConfig(gamma=1)``, ``gamma=0.6``: the
``paper`` default in the nominal and in an off-nominal world) /
``closest+bearing+gamma06`` and ``closest+bearing+condition+gamma06`` (the bearing rules
at gamma 0.6) / ``mvp`` (BlueSky's
modified voltage potential, the classic baseline), it reports time in loss of separation (share of
aircraft-steps whose exact between-step distance to some other aircraft is below 0.15
km), the filter-active share (aircraft-steps with a command modified by more than 1% of
an actuator range), infeasible events (CBF: the QP needed slack; MVP: the target speed
lies outside the speed range) and the mean filter time.

    python benchmarks/bench_safety_montecarlo.py [--episodes 3] [--steps 120] [--profile paper]
        [--equal-weights]

``--equal-weights``: the CBF filters with equal input weights, 30 s look-ahead and gamma
0.3 instead of the profile's defaults (and none of the rows that set gamma).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import step_dynamics, wrap_angle
from safety import BARRIERS, CBFConfig, CBFFilter, MVPConfig, MVPFilter, get_barrier_model

SEP_M = 150.0


def safe_start(
    rng: np.random.Generator,
    n: int,
    dyn: DynamicsConfig,
    area_m: float,
    min_m: float,
    cfg: CBFConfig,
) -> np.ndarray:
    model = get_barrier_model("closest_approach")
    params = CBFConfig(dynamics=dyn, margin_m=0.0).barrier_params()
    for _ in range(1000):
        pos = np.empty((0, 2))
        while len(pos) < n:
            p = rng.uniform(-area_m / 2, area_m / 2, 2)
            if len(pos) == 0 or np.min(np.hypot(*(pos - p).T)) >= min_m:
                pos = np.vstack((pos, p))
        theta = rng.uniform(-np.pi, np.pi, n)
        v = rng.uniform(dyn.v_min_mps, dyn.v_max_mps, n)
        state = np.column_stack((pos, theta, v))
        i, j = np.nonzero(~np.eye(n, dtype=bool))
        z = np.concatenate((state[i], state[j], np.zeros((i.size, 2))), axis=1)
        if model.evaluate_pairs(z, params)[:, 0].min() >= 0.0:
            return state
    raise RuntimeError("could not draw a safe start; enlarge --area-km")


def nominal_fn(mode: str, dyn: DynamicsConfig, rng: np.random.Generator, n: int):
    cmd = np.zeros((n, 2))
    until = np.zeros(n)

    def random_nominal(state: np.ndarray, t: int) -> np.ndarray:
        redraw = until <= t
        cmd[redraw, 0] = rng.uniform(-dyn.omega_max_radps, dyn.omega_max_radps, redraw.sum())
        cmd[redraw, 1] = rng.uniform(dyn.a_min_mps2, dyn.a_max_mps2, redraw.sum())
        until[redraw] = t + rng.integers(5, 16, redraw.sum())
        to_centre = wrap_angle(np.arctan2(-state[:, 1], -state[:, 0]) - state[:, 2])
        far = np.hypot(state[:, 0], state[:, 1]) > 4000.0
        out = cmd.copy()
        out[far, 0] = np.sign(to_centre[far]) * dyn.omega_max_radps
        return out

    def adversarial_nominal(state: np.ndarray, t: int) -> np.ndarray:
        d = state[:, None, :2] - state[None, :, :2]
        dist = np.hypot(d[..., 0], d[..., 1])
        np.fill_diagonal(dist, np.inf)
        near = np.argmin(dist, axis=1)
        rel = state[near, :2] - state[:, :2]
        err = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - state[:, 2])
        omega = np.clip(2.0 * err, -dyn.omega_max_radps, dyn.omega_max_radps)
        return np.column_stack((omega, np.full(n, dyn.a_max_mps2)))

    return random_nominal if mode == "random" else adversarial_nominal


def seg_min_dist(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    r0 = p0[:, None] - p0[None]
    d = (p1[:, None] - p1[None]) - r0
    dd = (d**2).sum(-1)
    t = np.clip(-(r0 * d).sum(-1) / np.where(dd > 0, dd, 1.0), 0, 1)
    m = r0 + t[..., None] * d
    out = np.sqrt((m**2).sum(-1))
    np.fill_diagonal(out, np.inf)
    return out.min(axis=1)


def run(args: argparse.Namespace) -> None:
    dyn = DynamicsConfig.from_profile(args.profile)
    filters = {"none": None}
    kw = {"weight_omega": 1.0, "horizon_s": 30.0, "gamma": 0.3} if args.equal_weights else {}
    for name in BARRIERS:
        filters[name] = CBFFilter(CBFConfig(dynamics=dyn, barrier=name, **kw))
    kw["barrier"] = "closest_approach"  # the closest+... rows
    for evasion in ("bearing", "predictive"):
        filters[f"closest+{evasion}"] = CBFFilter(CBFConfig(dynamics=dyn, evasion=evasion, **kw))
    for trigger in ("condition", "safe_set"):
        filters[f"closest+{trigger}"] = CBFFilter(
            CBFConfig(dynamics=dyn, evade_trigger=trigger, **kw)
        )
    filters["closest+bearing+condition"] = CBFFilter(
        CBFConfig(dynamics=dyn, evasion="bearing", evade_trigger="condition", **kw)
    )
    if not args.equal_weights:
        for label, gamma in (("gamma1", 1.0), ("gamma06", 0.6)):
            filters[f"closest+{label}"] = CBFFilter(CBFConfig(dynamics=dyn, gamma=gamma, **kw))
        for label, trigger in (("bearing", None), ("bearing+condition", "condition")):
            filters[f"closest+{label}+gamma06"] = CBFFilter(
                CBFConfig(dynamics=dyn, evasion="bearing", evade_trigger=trigger, gamma=0.6, **kw)
            )
    filters["mvp"] = MVPFilter(MVPConfig(dynamics=dyn))
    for filt in list(filters.values())[1:]:
        # warm-up (compiled kernels load or compile on the first call; not timed)
        warm = np.array([[[0.0, 0.0, 0.0, 60.0], [600.0, 0.0, np.pi, 60.0]]])
        filt.filter_world(
            warm, np.ones((1, 2), bool), np.zeros((1, 2, 2)), np.full((1, 2), dyn.v_max_mps)
        )
    n = args.aircraft
    print(
        f"Monte-Carlo: {n} aircraft, {args.episodes} episodes x {args.steps} s, "
        f"profile={args.profile}, area {args.area_km} km"
    )
    print(
        f"  {'nominal':<12}{'filter':<36}{'LoS time %':>11}{'min sep m':>11}"
        f"{'active %':>10}{'infeas ev':>10}{'ms/step':>9}"
    )
    for mode in args.modes:
        for fname, filt in filters.items():
            los = total = active_n = slack = 0
            t_filter = 0.0
            d_min = np.inf
            for ep in range(args.episodes):
                rng = np.random.default_rng(1000 * ep + 7)
                state = safe_start(
                    rng,
                    n,
                    dyn,
                    args.area_km * 1e3,
                    args.min_start_km * 1e3,
                    CBFConfig(dynamics=dyn),
                )
                nominal = nominal_fn(mode, dyn, np.random.default_rng(ep), n)
                vmax = np.full(n, dyn.v_max_mps)
                act = np.ones((1, n), dtype=bool)
                for t in range(args.steps):
                    u = nominal(state, t)
                    if filt is not None:
                        t0 = time.perf_counter()
                        safe, info = filt.filter_world(state[None], act, u[None], vmax[None])
                        t_filter += time.perf_counter() - t0
                        u = safe[0]
                        active_n += int(info["intervened"].sum())
                        slack += int(info["infeasible"].sum())
                    new = step_dynamics(state, u, dyn, vmax)
                    dm = seg_min_dist(state[:, :2], new[:, :2])
                    d_min = min(d_min, float(dm.min()))
                    los += int((dm < SEP_M).sum())
                    total += n
                    state = new
            steps = args.episodes * args.steps
            ms = 1e3 * t_filter / steps if filt is not None else float("nan")
            print(
                f"  {mode:<12}{fname:<36}{100 * los / total:>11.3f}{d_min:>11.1f}"
                f"{100 * active_n / total:>10.2f}{slack:>10d}{ms:>9.2f}"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aircraft", type=int, default=40)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--profile", default="paper", choices=("paper", "authors_code"))
    ap.add_argument("--area-km", type=float, default=8.0)
    ap.add_argument("--min-start-km", type=float, default=0.6)
    ap.add_argument(
        "--modes", nargs="+", default=["random", "adversarial"], choices=("random", "adversarial")
    )
    ap.add_argument("--equal-weights", action="store_true", help="see the module docstring")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
