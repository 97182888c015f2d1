"""The price of decentralization: the flown flow layers against a centralized optimum.

For one demand (``--rate``, aircraft per minute into the network; each entry point meters
at ``60 E / rate`` s, as ``layered-atm capacity``) and the same traffic (the trial's plan:
routes, demand times, speed ceilings), this compares:

* ``centralized``: the best joint plan of all aircraft along their routes (below), a plan
  in the point-mass model, not flown;
* ``scheduled (plan)``: the central first-come-first-served scheduler of
  :mod:`layered_atm.flow` in the same model (each aircraft released at its slot and
  flown at its planned speed, ``min(FlowConfig.planned_speed_kt, v_max)``): a feasible
  point of the centralized problem;
* ``scheduled``, ``adaptive``, ``fixed``: the flow layers flown in the simulator by the
  decentralized stack (``--controller``, default the learned policy, and ``--filter``,
  default the CBF filter, with ``--filter-barrier``, default the dynamics profile's).

Per row: the steady-state throughput (exits per minute over the middle half of the
exits, :func:`layered_atm.flow_metrics.steady_throughput_per_min`) and the total delay,
the sum over aircraft of ``exit time - demand time - free-flight time`` (s; the free
flight is the route's gate-centre polyline from the spawn point to the final goal at the
aircraft's ``v_max``; an aircraft that cuts inside the corridors at turns can beat it a
little; one that has not exited by the episode's end counts as exiting then, a lower
bound), with the gaps to the centralized plan in percent (the delay's not given where
the reference's total delay is below a minute) and in seconds per aircraft.

**The centralized problem** (point-mass model of the scheduler). Each aircraft ``i``
passes the points of its route in order: its spawn point, the entry gate of every merge
corridor on it, its final goal, at times ``t_ik``. Constraints: ``t_i0 >= demand_i``;
between consecutive points (route distance ``D``) a mean speed between ``v_min`` and
the aircraft's ``v_max``: ``D / v_max <= t_i,k+1 - t_ik <= D / v_min``; at every merge,
two aircraft pass its gate at least one slot width apart (``slot_spacing_km / v_max``,
the larger of the two; the separation by default), and at an entry point two releases at
least ``2
separation / spawn speed`` apart; aircraft that share their whole path up to a point
(one queue, one corridor) keep their demand order there (no overtaking). Objective: the
least total delay (equivalently the least sum of exit times). Orders at merges between
aircraft from different paths are free: a binary variable per such pair (big-M
disjunction), solved as a mixed-integer linear program by HiGHS
(:func:`scipy.optimize.milp`) to a relative gap of ``--mip-gap`` or ``--time-limit``
seconds; the table gives the solver's status, its best bound and the remaining gap, so
the reference is optimal up to that gap for this model. A nonlinear program over speed
profiles (IPOPT) was not used: the hard part is the order at the merges, which is
combinatorial, and a local solver fixes it by its start point without a bound; given
the orders, the problem here is linear and solved exactly.

What the reference is not: it ignores turn dynamics, the corridor walls and the
separation anywhere but at the merge gates, so flown stacks cannot reach it at high
demand; it is a reference, not a bound on what a simulator run achieves (the
throughput bound of :mod:`layered_atm.metrics` is the bound).

    python -m experiments.ablations.price_of_decentralization [--scenarios merge double_merge
        combined] [--agents 10 20 40] [--rate R] [--trials K] [--out F.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import scipy.sparse

from experiments.ablations.common import run_main
from experiments.eval_config import (
    FLOW_PARAMETERS,
    add_eval_arguments,
    admission_parameters,
    check_fallback_flags,
)
from experiments.evaluate import default_episode_s
from experiments.trials import (
    TrialSpec,
    atomic_write_text,
    build_stack,
    env_config,
    json_safe,
    run_barrier,
    trial_seed,
)
from layered_atm.config import DynamicsConfig, EnvConfig, TrafficConfig
from layered_atm.flow import (
    FlowConfig,
    merge_positions,
    route_gate_distances_m,
    scheduled_releases,
)
from layered_atm.metrics import episode_metrics
from layered_atm.network import Network, load_network
from layered_atm.rollout import run_episodes
from layered_atm.traffic import plan_episodes
from layered_atm.units import KM_TO_M, KT_TO_MPS
from layered_atm.validation import ConfigError

FLOWN = ("scheduled", "adaptive", "fixed")
SCENARIOS = ("merge", "double_merge", "combined")
MIN_REFERENCE_DELAY_S = 60.0  # below it the delay gap in percent is not given


@dataclasses.dataclass(frozen=True)
class Traffic:
    """One episode's demand in the point-mass model: per aircraft its demand time (s),
    route, entry point and highest speed (m/s)."""

    demand_s: np.ndarray
    route_id: np.ndarray
    entry_id: np.ndarray
    v_max_mps: np.ndarray


def route_points(network: Network, approach_km: float) -> list[list[tuple[int | None, float]]]:
    """Per route, its points in flight order as ``(merge corridor or None, route distance
    from the spawn point in m)``: the spawn point, each merge's entry gate, the goal."""
    gate = route_gate_distances_m(network, approach_km)
    position = merge_positions(network)
    out = []
    for r, ids in enumerate(network.routes):
        pts: list[tuple[int | None, float]] = [(None, 0.0)]
        merges = sorted((k[r], m) for m, k in position.items() if k[r] >= 0)
        pts += [(m, float(gate[r, k])) for k, m in merges]
        last = network.corridor(ids[-1])
        goal = gate[r, len(ids) - 1] + (last.length_km + network.goal_offset_km) * KM_TO_M
        pts.append((None, float(goal)))
        out.append(pts)
    return out


def _prefix(network: Network, r: int, m: int | None) -> tuple[str, ...]:
    """The corridors of route ``r`` up to merge ``m`` (its first corridor for the entry)."""
    ids = network.routes[r]
    if m is None:
        return ids[:1]
    return tuple(ids[: [network.corridor_index(c) for c in ids].index(m) + 1])


def solve_centralized(
    network: Network,
    traffic: Traffic,
    cfg: EnvConfig,
    time_limit_s: float,
    mip_gap: float,
) -> dict[str, Any]:
    """The centralized problem (module docstring): ``{"exit_s", "status", "objective_s",
    "bound_s", "gap", "binaries", "solve_s"}`` (objective and bound: total delay, s)."""
    points = route_points(network, cfg.approach_km)
    n = len(traffic.demand_s)
    v_min = cfg.dynamics.v_min_mps
    slot_m = (cfg.flow.slot_spacing_km or cfg.separation_km) * KM_TO_M
    entry_gap = 2.0 * cfg.separation_m / (cfg.spawn_speed_kt * KT_TO_MPS)
    index: list[list[int]] = []
    k = 0
    for i in range(n):
        m = len(points[traffic.route_id[i]])
        index.append(list(range(k, k + m)))
        k += m
    n_t = k
    rows: list[tuple[dict[int, float], float, float]] = []  # ({var: coef}, lo, hi)
    lb = np.full(n_t, 0.0)
    for i in range(n):
        pts, idx, v = points[traffic.route_id[i]], index[i], traffic.v_max_mps[i]
        lb[idx[0]] = traffic.demand_s[i]
        for a in range(len(pts) - 1):
            dist = pts[a + 1][1] - pts[a][1]
            rows.append(({idx[a + 1]: 1.0, idx[a]: -1.0}, dist / v, dist / v_min))
    # pairs that meet at a point: (i, j, var_i, var_j, minimum gap s, ordered?)
    meets = []
    for i in range(n):
        for j in range(i + 1, n):
            ri, rj = int(traffic.route_id[i]), int(traffic.route_id[j])
            w = slot_m / min(traffic.v_max_mps[i], traffic.v_max_mps[j])
            for a, (m, _) in enumerate(points[ri][:-1]):
                if m is None:
                    if traffic.entry_id[i] != traffic.entry_id[j]:
                        continue
                    b, gap = 0, entry_gap
                else:
                    hits = [b for b, (mm, _) in enumerate(points[rj][:-1]) if mm == m]
                    if not hits:
                        continue
                    b, gap = hits[0], w
                ordered = _prefix(network, ri, m) == _prefix(network, rj, m)
                meets.append((i, j, index[i][a], index[j][b], gap, ordered))
    free_order = [mt for mt in meets if not mt[5]]
    n_y = len(free_order)
    horizon = float(
        traffic.demand_s.max()
        + n * max(entry_gap, slot_m / traffic.v_max_mps.min())
        + max(p[-1][1] for p in points) / v_min
    )
    big = 2.0 * horizon
    for i, j, vi, vj, gap, ordered in meets:
        first, second = (vi, vj) if traffic.demand_s[i] <= traffic.demand_s[j] else (vj, vi)
        if ordered:
            rows.append(({second: 1.0, first: -1.0}, gap, np.inf))
    for y, (_, _, vi, vj, gap, _) in enumerate(free_order):
        # y = 1: i before j (t_j - t_i >= gap); y = 0: j before i (t_i - t_j >= gap)
        rows.append(({vj: 1.0, vi: -1.0, n_t + y: -big}, gap - big, np.inf))
        rows.append(({vi: 1.0, vj: -1.0, n_t + y: big}, gap, np.inf))
    n_var = n_t + n_y
    data, ri_, ci_ = [], [], []
    lo, hi = [], []
    for r, (coef, a, b) in enumerate(rows):
        for c, v in coef.items():
            ri_.append(r)
            ci_.append(c)
            data.append(v)
        lo.append(a)
        hi.append(b)
    A = scipy.sparse.csr_array((data, (ri_, ci_)), shape=(len(rows), n_var))
    exit_vars = [idx[-1] for idx in index]
    c = np.zeros(n_var)
    c[exit_vars] = 1.0
    bounds = scipy.optimize.Bounds(
        np.concatenate([lb, np.zeros(n_y)]),
        np.concatenate([np.full(n_t, horizon * 4), np.ones(n_y)]),
    )
    integrality = np.concatenate([np.zeros(n_t), np.ones(n_y)])
    t0 = time.perf_counter()
    res = scipy.optimize.milp(
        c,
        constraints=scipy.optimize.LinearConstraint(A, lo, hi),
        bounds=bounds,
        integrality=integrality,
        options={"time_limit": time_limit_s, "mip_rel_gap": mip_gap, "disp": False},
    )
    solve_s = time.perf_counter() - t0
    if res.x is None:
        raise ConfigError(f"centralized problem: no solution ({res.message})")
    goal = np.array([points[r][-1][1] for r in traffic.route_id])
    free = float((traffic.demand_s + goal / traffic.v_max_mps).sum())
    bound = getattr(res, "mip_dual_bound", None)
    return {
        "exit_s": res.x[exit_vars],
        "status": "optimal" if res.status == 0 else str(res.message),
        "objective_s": float(res.fun) - free,
        "bound_s": None if bound is None else float(bound) - free,
        "gap": getattr(res, "mip_gap", None),
        "binaries": n_y,
        "solve_s": solve_s,
    }


def steady_rate(exit_s: np.ndarray, n: int) -> float:
    """Exits per minute over the middle half of ``n`` aircraft's exits (as
    :func:`layered_atm.flow_metrics.steady_throughput_per_min`)."""
    ex = np.sort(exit_s[np.isfinite(exit_s)])
    lo, hi = n // 4, min(-(-3 * n // 4) - 1, ex.size - 1)
    if hi <= lo or ex[hi] <= ex[lo]:
        return float("nan")
    return float((hi - lo) / (ex[hi] - ex[lo]) * 60.0)


def _episode_exits(spec: TrialSpec) -> tuple[np.ndarray, float]:
    """Fly one trial: its exit times (s; the episode's end for aircraft that did not
    exit) and its minimum separation (km)."""
    cfg = env_config(spec)
    stack = build_stack(spec, cfg)
    rec, _ = run_episodes(load_network(spec.scenario), stack, spec.agents, cfg, [spec.seed])[0]
    f = rec.finish_step.astype(float)
    exits = np.where(f >= 0, f, rec.num_steps) * rec.dt_s
    return exits, episode_metrics(rec)["min_separation_km"]


def compare(
    scenario: str, agents: int, rate: float, seed: int, args: argparse.Namespace
) -> dict[str, Any]:
    """One comparison (module docstring) for the traffic of ``seed``: rows by label and
    the solver's report."""
    network = load_network(scenario)
    interval = 60.0 * len(network.entry_corridors) / rate
    barrier = run_barrier(args.filter, args.dynamics, args.filter_barrier)
    cfg = EnvConfig(
        dynamics=DynamicsConfig.from_profile(args.dynamics),
        metering_interval_s=interval,
        traffic=TrafficConfig(mode=args.traffic),
        spawn_lookahead_s=args.spawn_lookahead_s,
    )
    plan = plan_episodes(network, agents, [cfg], [seed])
    v_plan = np.minimum(cfg.flow.planned_speed_kt * KT_TO_MPS, plan.v_max[0])
    traffic = Traffic(plan.spawn_time[0], plan.route_id[0], plan.entry_id[0], plan.v_max[0])
    points = route_points(network, cfg.approach_km)
    goal = np.array([points[r][-1][1] for r in traffic.route_id])
    free = traffic.demand_s + goal / traffic.v_max_mps

    def row(exit_s: np.ndarray) -> dict[str, Any]:
        return {
            "throughput_per_min": steady_rate(exit_s, agents),
            "total_delay_s": float((exit_s - free).sum()),
        }

    central = solve_centralized(network, traffic, cfg, args.time_limit, args.mip_gap)
    rows = {"centralized": row(central["exit_s"])}
    release = scheduled_releases(
        network,
        plan.spawn_time,
        plan.route_id,
        plan.entry_id,
        plan.v_max,
        cfg.flow,
        cfg.separation_km,
        cfg.spawn_speed_kt,
        cfg.approach_km,
    )[0]
    rows["scheduled (plan)"] = row(release + goal / v_plan)
    for flow in FLOWN:
        params = admission_parameters(args, args.controller) if flow == "adaptive" else {}
        env = cfg.with_updates(flow=FlowConfig(mode=flow, **params))
        spec = TrialSpec(
            scenario=scenario,
            agents=agents,
            trial=0,
            seed=seed,
            controller=args.controller,
            filter=args.filter,
            dynamics=args.dynamics,
            traffic=args.traffic,
            episode_s=default_episode_s(network, agents, env),
            flow=flow,
            metering_interval_s=interval,
            evasion=args.evasion,
            evade_trigger=args.evade_trigger,
            filter_gamma=args.filter_gamma,
            filter_barrier=barrier,
            spawn_lookahead_s=args.spawn_lookahead_s,
            **params,
        )
        exits, min_sep = _episode_exits(spec)
        rows[flow] = {**row(exits), "min_separation_km": min_sep}
    ref = rows["centralized"]
    for r in rows.values():
        r["throughput_gap_pct"] = 100.0 * (r["throughput_per_min"] / ref["throughput_per_min"] - 1)
        r["delay_gap_pct"] = (
            100.0 * (r["total_delay_s"] / ref["total_delay_s"] - 1)
            if ref["total_delay_s"] >= MIN_REFERENCE_DELAY_S
            else None
        )
    return {
        "scenario": scenario,
        "agents": agents,
        "rate_per_min": rate,
        "seed": seed,
        "flow_parameters": admission_parameters(args, args.controller),
        "filter": args.filter,
        "filter_barrier": barrier,
        "rows": rows,
        "solver": {k: v for k, v in central.items() if k != "exit_s"},
    }


def format_table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| network | N | demand /min | seed | plan | throughput /min | gap % | total delay s "
        "| gap % | gap s per aircraft | min sep km |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        ref = r["rows"]["centralized"]["total_delay_s"]
        for label, x in r["rows"].items():
            ms, dg = x.get("min_separation_km"), x["delay_gap_pct"]
            lines.append(
                f"| {r['scenario']} | {r['agents']} | {r['rate_per_min']:g} | {r['seed']} | "
                f"{label} | {x['throughput_per_min']:.2f} | {x['throughput_gap_pct']:+.1f} | "
                f"{x['total_delay_s']:.0f} | {'n/a' if dg is None else f'{dg:+.0f}'} | "
                f"{(x['total_delay_s'] - ref) / r['agents']:+.1f} | "
                + ("" if ms is None else f"{ms:.3f}")
                + " |"
            )
    lines += [
        "",
        "Centralized reference, HiGHS: total delay of the plan found, the solver's bound on "
        "the optimum, the relative gap between them.",
        "",
        "| network | N | seed | status | binaries | total delay s | bound s | gap | solve s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        s = r["solver"]
        gap = s["gap"]
        bound = s["bound_s"]
        lines.append(
            f"| {r['scenario']} | {r['agents']} | {r['seed']} | {s['status']} | {s['binaries']} | "
            f"{s['objective_s']:.1f} | {'n/a' if bound is None else f'{bound:.1f}'} | "
            f"{'n/a' if gap is None else f'{gap:.2e}'} | {s['solve_s']:.1f} |"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.ablations.price_of_decentralization",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), metavar="NAME")
    p.add_argument("--agents", type=int, nargs="+", default=[10, 20, 40], metavar="N")
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="R",
        help="demand, aircraft per minute into the network (default: the paper's 15 s "
        "metering at every entry point)",
    )
    p.add_argument("--trials", type=int, default=1, help="traffic draws per count (default 1)")
    p.add_argument("--seed", type=int, default=0, help="base seed, an integer >= 0")
    p.add_argument("--controller", choices=("marl", "rule"), default="marl")
    p.add_argument("--filter", choices=("cbf", "none"), default="cbf")
    p.add_argument("--dynamics", choices=("paper", "authors_code"), default="paper")
    p.add_argument("--traffic", choices=("stochastic", "deterministic"), default="stochastic")
    p.add_argument("--time-limit", type=float, default=60.0, metavar="S", help="per MILP, s")
    p.add_argument("--mip-gap", type=float, default=1e-4, help="relative optimality gap")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the results (JSON)")
    add_eval_arguments(
        p,
        (
            *FLOW_PARAMETERS,
            "evasion",
            "evade_trigger",
            "filter_gamma",
            "filter_barrier",
            "spawn_lookahead_s",
        ),
    )
    return p


def run(argv: list[str] | None = None) -> str:
    args = build_parser().parse_args(argv)
    for name in args.scenarios:
        if load_network(name).randomized:
            raise ConfigError(f"--scenarios {name}: the randomized single corridor has no merges")
    for n in args.agents:
        if n < 2:
            raise ConfigError(f"--agents {n}: needs at least 2 aircraft")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise ConfigError(f"--rate {args.rate:g}: a demand must be > 0 aircraft per minute")
    if args.trials < 1:
        raise ConfigError(f"--trials {args.trials} must be >= 1")
    check_fallback_flags(args)
    if args.time_limit <= 0:
        raise ConfigError(f"--time-limit {args.time_limit:g} must be > 0")
    if not 0 <= args.mip_gap < 1:
        raise ConfigError(f"--mip-gap {args.mip_gap:g} must lie in [0, 1)")
    FlowConfig(mode="adaptive", **admission_parameters(args, args.controller)).validate()
    results = []
    for name in args.scenarios:
        rate = args.rate or 60.0 * len(load_network(name).entry_corridors) / 15.0
        for n in args.agents:
            for t in range(args.trials):
                results.append(compare(name, n, rate, trial_seed(args.seed, n, t), args))
    if args.out:
        atomic_write_text(Path(args.out), json.dumps(json_safe(results), indent=1) + "\n")
    return format_table(results)


if __name__ == "__main__":
    sys.exit(run_main(run))
