"""``layered-atm eval``: fly many trials of a scenario and write per-trial records and a summary.

Outputs under ``--out DIR``:

* ``trials/N010_t0000.json`` - one file per finished trial (the resume store);
* ``trials.csv`` - one row per trial: its spec (scenario, agents, trial, seed, filter,
  traffic, ...) and every metric; ``routes.csv`` - one row per trial and route (Table VII);
  ``corridors.csv`` - one row per trial and corridor: time in it and % of that outside
  its walls (where C% is lost);
* ``episodes/N010_t0000.npz`` - per-step records of the first ``--save-episodes`` trials of
  each aircraft count (for ``layered-atm plot``);
* ``summary.json`` - the contract read by other tools (see :func:`build_summary`), with
  mean and std over trials per aircraft count; ``run.json`` the run's settings;
  ``timing.json`` wall-clock times (kept out of the summary so that it is reproducible).

Default episode length (``--episode-s`` overrides), :func:`default_episode_s`: long enough
that S% is not cut by time for reasonable controllers; episodes end early once every
aircraft has finished, so a generous cap costs nothing for completed runs. With ``v_ref``
= 45 m/s (about 87 kt, a slow flow), ``k`` the most aircraft entering at one entry point
and ``L`` the longest route (approach + corridors + gaps + goal offset)::

    T = max(200, ceil50(1.25 * (L / v_ref + spawn_span)))
    spawn_span = (k - 1) * metering_interval_s          (metered)
               = (k - 1) * queue_gap_km / v_ref          (queue)

Under ``--traffic stochastic`` (the default; ``TrafficConfig``) ``L`` grows by the
along-track spawn jitter and a metered ``spawn_span`` by the release-time jitter and
``k - 1`` times the part of the minimum release gap beyond the nominal one (none with
the defaults), the latest a last release can come.

Under a flow layer other than ``fixed`` (``--flow``, :mod:`layered_atm.flow`) the releases
follow the network's capacity, not the demand: ``spawn_span`` is then at least ``(N - 1)``
aircraft at :data:`FLOW_CAPACITY_FLOOR_PER_MIN` per minute, a rate below the measured
capacity of every built-in network (README), so that every aircraft gets in.

For the randomized single corridor, ``L`` is the longest possible queue plus corridor and
goal offset. For the built-ins with 15 s metering this gives 250-950 s (paper Table II:
200-500 s, with all aircraft queued at t = 0; ``--spawn queue`` gives shorter episodes).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats

from experiments.eval_config import (
    EVADE_TRIGGERS,
    EVASIONS,
    FILTER_BARRIERS,
    FILTERS,
    FLOW_PARAMETERS,
    OFF_NOMINAL_FIELDS,
    EvalConfig,
    add_eval_arguments,
    admission_parameters,
    off_nominal_label,
    off_nominal_parts,
)
from experiments.trials import (
    BARRIER_WRITTEN_BEFORE,
    SHIPPED_POLICIES,
    TrialSpec,
    TrialStore,
    atomic_write_text,
    check_policy,
    default_policy_for,
    gamma_written_before,
    intent_written_before,
    json_safe,
    lockstep_capacity,
    paper_trials,
    resolve_controller,
    run_barrier,
    run_trials,
    trial_seed,
)
from layered_atm.config import (
    SPAWN_LOOKAHEAD_S,
    TRAFFIC_MODES,
    DynamicsConfig,
    EnvConfig,
    TrafficConfig,
)
from layered_atm.flow import FLOW_MODES, FlowConfig
from layered_atm.network import BUILTIN_NETWORKS, entry_conflicts, load_network
from layered_atm.validation import ConfigError
from safety.cbf_filter import PROFILE_DEFAULTS, CBFConfig

PAPER_METRICS = ("conformance_pct", "completion_pct", "avg_speed_kt", "intervention_pct")
EXTRA_METRICS = (
    "intervention_exact_pct",
    "avg_speed_from_spawn_kt",
    "intervention_flight_pct",
    "intervention_exact_flight_pct",
    "min_separation_km",
    "intervention_exact_coop_pct",
    "min_separation_coop_km",
    "intervention_exact_noncoop_pct",
    "min_separation_noncoop_km",
    "nmac_count",
    "filter_intervention_pct",
    "filter_intervention_any_pct",
    "filter_infeasible_count",
    "filter_infeasible_pct",
    "filter_mean_abs_delta_omega_radps",
    "filter_mean_abs_delta_a_mps2",
    "travel_time_s",
    "free_flow_time_s",
    "travel_time_ratio",
    "throughput_peak_per_min",
    "throughput_bound_peak_per_min",
    "throughput_reference_peak_per_min",
    "episode_time_s",
    "entry_delay_mean_s",
    "entry_delay_max_s",
    "throughput_steady_per_min",
)
METRICS = PAPER_METRICS + EXTRA_METRICS
ROUTE_METRICS = ("shortest_km", "centerline_km", "actual_km", "speed_kt")
SPEC_COLUMNS = (
    "scenario",
    "agents",
    "trial",
    "seed",
    "controller",
    "policy",
    "filter",
    "filter_walls",
    "evasion",
    "evade_trigger",
    "filter_gamma",
    "filter_barrier",
    "dynamics",
    "spawn",
    "spawn_lookahead_s",
    "traffic",
    "episode_s",
    "num_slow",
    "route_assignment",
    "nmac_km",
    "flow",
    *FLOW_PARAMETERS,
    *OFF_NOMINAL_FIELDS,
)
V_REF_MPS = 45.0
# releases per minute the episode length of a flow-managed run allows for (module docstring)
FLOW_CAPACITY_FLOOR_PER_MIN = 3.0
# 3: the flow layer (``flow``), entry delays, steady-state throughput, travel time from
# the demand time
SUMMARY_VERSION = 3
STAT_KEYS = ("mean", "std", "n", "ci95")  # a metric's statistics (trial_stats)
# memory per trial (see estimate_trial_bytes): per aircraft-step of the episode record
# and the simulator's step, and per aircraft pair (the metered spawn's pairwise checks)
RECORD_BYTES_PER_AIRCRAFT_STEP = 64
PAIR_BYTES = 48
TRIAL_BASE_BYTES = 400 * 2**20


def cpu_count() -> int:
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not Linux
        return max(os.cpu_count() or 1, 1)


# ---------------------------------------------------------------------------- defaults
def default_episode_s(network: Any, agents: int, cfg: Any) -> float:
    """Episode length for ``agents`` aircraft on ``network`` (module docstring)."""
    if network.randomized:
        r = cfg.single
        length_km = (
            r.first_gap_km + agents * r.spawn_gap_km_max + r.length_km_max + r.goal_offset_km
        )
        span = 0.0
    else:
        n_routes = len(network.routes)
        entries = network.entry_corridors
        rid = np.arange(agents) % n_routes
        eid = np.array([entries.index(network.routes[r][0]) for r in rid])
        k = int(np.bincount(eid).max())
        if cfg.route_assignment == "random":
            k = min(agents, int(math.ceil(1.5 * k)))
        length_km = (
            cfg.approach_km
            + network.goal_offset_km
            + max(network.route_length_km(i) for i in range(n_routes))
        )
        if cfg.spawn == "metered":
            span = (k - 1) * cfg.metering_interval_s
        else:
            span = (k - 1) * cfg.queue_gap_km * 1000.0 / V_REF_MPS
        tr = cfg.traffic
        if tr.stochastic:
            length_km += tr.spawn_along_jitter_km
            if cfg.spawn == "metered":
                late = max(tr.metering_min_gap_s - cfg.metering_interval_s, 0.0)
                span += tr.metering_jitter_s + (k - 1) * late
        if cfg.flow.mode != "fixed":
            span = max(span, (agents - 1) * 60.0 / FLOW_CAPACITY_FLOOR_PER_MIN)
    t = 1.25 * (length_km * 1000.0 / V_REF_MPS + span)
    return float(max(200.0, 50.0 * math.ceil(t / 50.0)))


def estimate_trial_bytes(agents: int, episode_s: float, dt_s: float = 1.0, trials: int = 1) -> int:
    """Memory a worker flying ``trials`` trials of ``agents`` aircraft in lockstep needs
    (bytes, an upper estimate): per trial the per-step episode record and the pairwise
    arrays of a simulator step, plus the fixed cost of a worker process (interpreter,
    torch, compiled kernels)."""
    steps = int(math.ceil(episode_s / dt_s))
    return TRIAL_BASE_BYTES + trials * (
        RECORD_BYTES_PER_AIRCRAFT_STEP * steps * agents + PAIR_BYTES * agents * agents
    )


def available_memory_bytes() -> int | None:
    """Memory available to new work now (Linux ``MemAvailable``), else None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _gib(x: float) -> str:
    return f"{x / 2**30:,.1f} GiB"


def check_memory(agents: int, episode_s: float, parallel: int, lockstep: int = 1) -> None:
    """Refuse (ConfigError, naming ``--agents``) a run whose trials cannot fit in memory:
    ``parallel`` workers each flying up to ``lockstep`` trials at once."""
    have = available_memory_bytes()
    if have is None:
        return
    one = estimate_trial_bytes(agents, episode_s)
    if one > have:
        raise ConfigError(
            f"--agents {agents}: one trial needs about {_gib(one)} of memory "
            f"({episode_s:.0f} s episode), this machine has {_gib(have)} "
            "available; use fewer aircraft"
        )
    need = estimate_trial_bytes(agents, episode_s, trials=lockstep)
    if need * parallel > have:
        raise ConfigError(
            f"--agents {agents}: {parallel} workers flying up to {lockstep} "
            f"trials each need about {_gib(need * parallel)} of memory, this "
            f"machine has {_gib(have)} available; use --workers "
            f"{max(1, have // need)}"
        )


def num_slow_for(het: float, agents: int) -> int:
    """Slow aircraft per episode: ``K`` or ``round(x N)`` for a fraction ``x``."""
    k = int(math.floor(het * agents + 0.5)) if 0 < het < 1 else int(het)
    if k > agents:
        raise ConfigError(f"--heterogeneous {int(het)} exceeds the number of aircraft ({agents})")
    return k


# ---------------------------------------------------------------------------- parser
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``layered-atm eval``: every :class:`EvalConfig` field."""
    add_eval_arguments(p, required=("scenario", "out"))


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a controller on a scenario over many trials",
        description=__doc__.split("\n\n")[0],
    )
    add_arguments(p)
    p.set_defaults(func=main)
    return p


# ---------------------------------------------------------------------------- planning
def plan_specs(cfg: EvalConfig) -> tuple[list[TrialSpec], dict[str, Any]]:
    """Check the config and return the trial specs and the run settings (``run.json``)."""
    cfg = cfg.checked()
    het = cfg.heterogeneous
    controller = resolve_controller(cfg.controller, cfg.policy)
    policy = None
    if controller == "marl":
        if cfg.policy in SHIPPED_POLICIES:
            policy = cfg.policy
        elif cfg.policy:
            policy = str(Path(cfg.policy).resolve())
        else:
            policy = default_policy_for(cfg.dynamics)
        check_policy(policy, cfg.dynamics)
    admission = admission_parameters(cfg, controller) if cfg.flow == "adaptive" else {}
    scenario = cfg.scenario
    network = load_network(scenario)
    if scenario not in BUILTIN_NETWORKS:
        scenario = str(Path(scenario).resolve())
    base = EnvConfig(
        dynamics=DynamicsConfig.from_profile(cfg.dynamics),
        spawn=cfg.spawn,
        spawn_lookahead_s=cfg.spawn_lookahead_s,
        route_assignment=cfg.route_assignment,
        traffic=TrafficConfig(mode=cfg.traffic_mode),
        flow=FlowConfig(mode=cfg.flow, **admission),
        **off_nominal_parts(cfg),
    )
    evasion, evade_trigger = evasion_of(cfg)
    barrier = run_barrier(cfg.filter, cfg.dynamics, cfg.filter_barrier)
    off_nominal = {name: getattr(cfg, name) for name in OFF_NOMINAL_FIELDS}
    if not off_nominal["noise_m"]:  # the tracker acts on traffic noise only
        off_nominal["track_window_s"] = 0.0
    if not off_nominal["dropout"]:  # coasting acts on dropout only
        off_nominal["coast_s"] = 0.0
    if not base.actuation.command_delay_s or not base.actuation.delay_compensation:
        off_nominal["no_intent_broadcast"] = False  # the intent acts in the compensation only
    if not base.off_nominal:  # detection is part of the off-nominal world's perception
        off_nominal["detect_window_s"] = 0.0
    net_warnings = entry_conflicts(network, base.separation_km, base.approach_km)
    specs: list[TrialSpec] = []
    per_n: dict[str, dict[str, Any]] = {}
    for n in cfg.agents:
        n_trials = cfg.trials or paper_trials(n)
        ep = cfg.episode_s or default_episode_s(network, n, base)
        k = num_slow_for(het, n)
        base.with_updates(episode_s=ep, num_slow=k)  # validates
        lockstep = min(n_trials, lockstep_capacity(n, ep))
        check_memory(n, ep, min(cfg.workers or cpu_count(), n_trials), lockstep)
        per_n[str(n)] = {"trials": n_trials, "episode_s": ep, "num_slow": k}
        for t in range(n_trials):
            specs.append(
                TrialSpec(
                    scenario=scenario,
                    agents=n,
                    trial=t,
                    seed=trial_seed(cfg.seed, n, t),
                    controller=controller,
                    policy=policy,
                    filter=cfg.filter,
                    filter_walls=cfg.filter_walls,
                    evasion=evasion,
                    evade_trigger=evade_trigger,
                    filter_gamma=cfg.filter_gamma,
                    filter_barrier=barrier,
                    dynamics=cfg.dynamics,
                    spawn=cfg.spawn,
                    spawn_lookahead_s=float(cfg.spawn_lookahead_s),
                    traffic=cfg.traffic_mode,
                    episode_s=float(ep),
                    num_slow=k,
                    route_assignment=cfg.route_assignment,
                    nmac_km=float(cfg.nmac_km),
                    save_episode=t < cfg.save_episodes,
                    flow=cfg.flow,
                    merge_gap_km=admission.get("merge_gap_km"),
                    merge_spacing_km=admission.get("merge_spacing_km"),
                    merge_angle_free_deg=admission.get("merge_angle_free_deg"),
                    **off_nominal,
                )
            )
    run = {
        "scenario": scenario,
        "network": network.name,
        "controller": controller,
        "policy": policy,
        "filter": cfg.filter,
        "filter_walls": cfg.filter_walls,
        "evasion": evasion,
        "evade_trigger": evade_trigger,
        "filter_gamma": cfg.filter_gamma,
        "filter_barrier": barrier,
        "dynamics": cfg.dynamics,
        "spawn": cfg.spawn,
        "spawn_lookahead_s": float(cfg.spawn_lookahead_s),
        "traffic": cfg.traffic_mode,
        "flow": cfg.flow,
        "flow_parameters": admission,
        "route_assignment": cfg.route_assignment,
        "heterogeneous": het,
        "seed": int(cfg.seed),
        "nmac_km": float(cfg.nmac_km),
        "episode_s_override": cfg.episode_s,
        "trials": int(cfg.trials or max(paper_trials(n) for n in cfg.agents)),
        "agents": {k: v for k, v in per_n.items()},
        "off_nominal": off_nominal,
        "env_config": base.to_dict(),
        "network_warnings": net_warnings,
    }
    return specs, run


_RUN_IDENTITY = (
    "scenario",
    "controller",
    "policy",
    "filter",
    "filter_walls",
    "evasion",
    "evade_trigger",
    "filter_gamma",
    "filter_barrier",
    "dynamics",
    "spawn",
    "spawn_lookahead_s",
    "traffic",
    "route_assignment",
    "heterogeneous",
    "seed",
    "nmac_km",
    "episode_s_override",
    "flow",
    "flow_parameters",
    "off_nominal",
)
# what a run.json written before the key (or one of its fields) meant: the nominal world,
# no tracker, no coasting and no non-yielding detection (runs before them had none)
NOMINAL_WORLD = {
    **{f.name: f.default for f in dataclasses.fields(EvalConfig) if f.name in OFF_NOMINAL_FIELDS},
    "track_window_s": 0.0,
    "coast_s": 0.0,
    "detect_window_s": 0.0,
}
_RUN_DEFAULTS = {
    "filter_walls": False,
    "filter_barrier": BARRIER_WRITTEN_BEFORE,
    "evasion": "bearing",
    "evade_trigger": "condition",
    "spawn_lookahead_s": 0.0,
    "traffic": "deterministic",
    "off_nominal": NOMINAL_WORLD,
    "flow": "fixed",
    "flow_parameters": {},
}


def check_run_dir(out: Path, run: dict[str, Any]) -> None:
    """Refuse to mix two different runs in one folder (resume needs the same settings)."""
    p = out / "run.json"
    if not p.is_file():
        return
    try:
        old = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        old = exc
    if not isinstance(old, dict):
        raise ConfigError(
            f"{p} is unreadable or corrupt, so the trials in {out} cannot be "
            "matched to these settings; to start over, delete the folder or "
            "use another --out"
        )

    def recorded(k: str) -> Any:  # noqa: ANN401 - what the old run meant by k
        if k == "filter_gamma" and k not in old:
            return gamma_written_before(old.get("filter", "none"), old.get("dynamics", "paper"))
        v = old.get(k, _RUN_DEFAULTS.get(k))
        if k == "off_nominal" and isinstance(v, dict):  # fields added since: nominal
            if "no_intent_broadcast" not in v:  # compensated delays without the intent
                v = {**v, "no_intent_broadcast": intent_written_before(v)}
            v = {**NOMINAL_WORLD, **v}
        return v

    diff = [k for k in _RUN_IDENTITY if recorded(k) != run.get(k)]
    if diff:
        raise ConfigError(
            f"{out} holds a run with other settings ({', '.join(diff)} differ); "
            "use another --out or delete the folder"
        )


# ---------------------------------------------------------------------------- summary
def trial_stats(values: Sequence[Any]) -> dict[str, float | int | None]:  # noqa: ANN401
    """Statistics over trials of one metric, from its finite values: ``mean``, sample
    ``std`` (ddof=1; 0 for one value), ``n`` (values used) and ``ci95``, the half-width
    of the 95% confidence interval of the mean, ``t_{0.975, n-1} std / sqrt(n)``
    (Student t; null below two values). Undefined everywhere: mean and std null."""
    x = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if not n:
        return {"mean": None, "std": None, "n": 0, "ci95": None}
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    ci = float(scipy.stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else None
    return {"mean": float(x.mean()), "std": std, "n": n, "ci95": ci}


def build_summary(run: dict[str, Any], results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The ``summary.json`` contract.

    ``{"scenario", "controller", "filter", "dynamics", "trials", "seed", "results":
    {"<N>": {"<metric>": {"mean", "std", "n", "ci95"}}}}`` plus informative keys
    (``heterogeneous``, ``spawn``, ``traffic``, ``flow``, ``trials_by_agents``,
    ``episode_s``, ``num_slow``, ``routes``, ``corridors``, ...). The statistics are over
    trials (:func:`trial_stats`: mean, sample standard deviation, number of trials with a
    value, half-width of the 95% confidence interval of the mean); a metric that is
    undefined in every trial is ``null``. ``corridors`` pools each corridor's
    time over the trials: ``{"<N>": {"<corridor>": {"in_corridor_s", "outside_pct"}}}``,
    the time per trial and the share of all of it outside the walls.
    """
    by_n: dict[int, list[dict[str, Any]]] = {}
    for r in results:
        by_n.setdefault(int(r["spec"]["agents"]), []).append(r)
    res_out: dict[str, Any] = {}
    routes_out: dict[str, Any] = {}
    corridors_out: dict[str, Any] = {}
    for n in sorted(by_n):
        rows = sorted(by_n[n], key=lambda r: r["spec"]["trial"])
        res_out[str(n)] = {m: trial_stats([r["row"].get(m) for r in rows]) for m in METRICS}
        per_route: dict[str, list[dict[str, Any]]] = {}
        for r in rows:
            for rt in r["routes"]:
                per_route.setdefault(rt["route"], []).append(rt)
        if per_route:
            routes_out[str(n)] = {
                name: {
                    **{m: trial_stats([x.get(m) for x in lst]) for m in ROUTE_METRICS},
                    "aircraft": int(sum(x["aircraft"] for x in lst)),
                    "finished": int(sum(x["finished"] for x in lst)),
                    **(
                        {"through_gates": int(sum(x["through_gates"] for x in lst))}
                        if all("through_gates" in x for x in lst)
                        else {}
                    ),
                }
                for name, lst in per_route.items()
            }
        per_corridor: dict[str, list[dict[str, Any]]] = {}
        for r in rows:
            for c in r.get("corridors", []):
                per_corridor.setdefault(c["corridor"], []).append(c)
        if per_corridor:
            corridors_out[str(n)] = {}
            for cid, lst in per_corridor.items():
                t = sum(c["in_corridor_s"] for c in lst)
                out_s = sum(
                    c["in_corridor_s"] * c["outside_pct"] / 100.0 for c in lst if c["in_corridor_s"]
                )
                corridors_out[str(n)][cid] = {
                    "in_corridor_s": t / len(lst),
                    "outside_pct": 100.0 * out_s / t if t else None,
                }
    agents = run["agents"]
    return json_safe(
        {
            "scenario": run["scenario"],
            "controller": run["controller"],
            "filter": run["filter"],
            "filter_walls": bool(run.get("filter_walls", False)),
            "evasion": run.get("evasion", "bearing"),
            "evade_trigger": run.get("evade_trigger", "condition"),
            "filter_gamma": run.get(
                "filter_gamma", gamma_written_before(run["filter"], run["dynamics"])
            ),
            "filter_barrier": run.get("filter_barrier", BARRIER_WRITTEN_BEFORE),
            "dynamics": run["dynamics"],
            "trials": run["trials"],
            "seed": run["seed"],
            "results": res_out,
            "version": SUMMARY_VERSION,
            "network": run.get("network"),
            "policy": run.get("policy"),
            "spawn": run["spawn"],
            "spawn_lookahead_s": float(run.get("spawn_lookahead_s", 0.0)),
            "traffic": run.get("traffic", "deterministic"),
            "flow": run.get("flow", "fixed"),
            "flow_parameters": dict(run.get("flow_parameters") or {}),
            "route_assignment": run["route_assignment"],
            "heterogeneous": run["heterogeneous"],
            "nmac_km": run["nmac_km"],
            "trials_by_agents": {k: v["trials"] for k, v in agents.items()},
            "episode_s": {k: v["episode_s"] for k, v in agents.items()},
            "num_slow": {k: v["num_slow"] for k, v in agents.items()},
            "routes": routes_out,
            "corridors": corridors_out,
            "network_warnings": list(run.get("network_warnings") or []),
            "off_nominal": run.get("off_nominal", NOMINAL_WORLD),
        }
    )


def is_stat(st: Any) -> bool:  # noqa: ANN401
    """``st`` has the keys of :func:`trial_stats` (``n`` and ``ci95`` optional: summaries
    of version 1 have mean and std only)."""
    return (
        isinstance(st, dict)
        and {"mean", "std"} <= set(st) <= set(STAT_KEYS)
        and (
            st.get("n") is None
            or (isinstance(st["n"], int) and not isinstance(st["n"], bool) and st["n"] >= 0)
        )
    )


def validate_summary(d: Any) -> None:
    """Raise :class:`ConfigError` naming every way ``d`` breaks the summary contract."""
    errs: list[str] = []
    if not isinstance(d, dict):
        raise ConfigError("summary must be a JSON object")
    for key, typ in (
        ("scenario", str),
        ("controller", str),
        ("filter", str),
        ("dynamics", str),
        ("trials", int),
        ("seed", int),
        ("results", dict),
    ):
        if key not in d:
            errs.append(f"missing key {key!r}")
        elif not isinstance(d[key], typ) or isinstance(d[key], bool):
            errs.append(f"{key!r} must be {typ.__name__}")
    if d.get("controller") not in ("marl", "rule"):
        errs.append("'controller' must be 'marl' or 'rule'")
    if d.get("filter") not in FILTERS:
        errs.append(f"'filter' must be one of {', '.join(map(repr, FILTERS))}")
    if "filter_walls" in d and not isinstance(d["filter_walls"], bool):
        errs.append("'filter_walls' must be true or false")
    elif d.get("filter_walls") and d.get("filter") != "cbf":
        errs.append("'filter_walls' is only true with 'filter' 'cbf'")
    for key, choices, plain in (
        ("evasion", EVASIONS, "bearing"),
        ("evade_trigger", EVADE_TRIGGERS, "condition"),
    ):
        if d.get(key, plain) not in choices:
            errs.append(f"{key!r} must be one of {list(choices)}")
        elif d.get(key, plain) != plain and d.get("filter") != "cbf":
            errs.append(f"{key!r} is only {d[key]!r} with 'filter' 'cbf'")
    barrier = d.get("filter_barrier", BARRIER_WRITTEN_BEFORE)
    if barrier not in FILTER_BARRIERS:
        errs.append(f"'filter_barrier' must be one of {list(FILTER_BARRIERS)}")
    elif barrier != BARRIER_WRITTEN_BEFORE and d.get("filter") != "cbf":
        errs.append(f"'filter_barrier' is only {barrier!r} with 'filter' 'cbf'")
    gamma = d.get("filter_gamma")
    if gamma is not None:
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0 < gamma <= 1:
            errs.append("'filter_gamma' must be null or a number in (0, 1]")
        elif d.get("filter") != "cbf":
            errs.append("'filter_gamma' is only set with 'filter' 'cbf'")
    if d.get("dynamics") not in ("paper", "authors_code"):
        errs.append("'dynamics' must be 'paper' or 'authors_code'")
    if d.get("traffic", "deterministic") not in TRAFFIC_MODES:
        errs.append(f"'traffic' must be one of {list(TRAFFIC_MODES)}")
    if d.get("flow", "fixed") not in FLOW_MODES:
        errs.append(f"'flow' must be one of {list(FLOW_MODES)}")
    params = d.get("flow_parameters", {})
    if not isinstance(params, dict) or any(
        k not in FLOW_PARAMETERS or isinstance(v, bool) or not isinstance(v, (int, float))
        for k, v in params.items()
    ):
        errs.append(f"'flow_parameters' must map some of {list(FLOW_PARAMETERS)} to numbers")
    for n, metrics in (d.get("results") or {}).items():
        if not (isinstance(n, str) and n.isdigit() and int(n) >= 1):
            errs.append(f"results key {n!r} must be a positive aircraft count")
        if not isinstance(metrics, dict):
            errs.append(f"results[{n!r}] must be an object")
            continue
        for m in PAPER_METRICS:
            if m not in metrics:
                errs.append(f"results[{n!r}] lacks {m!r}")
        for m, st in metrics.items():
            if not is_stat(st):
                errs.append(
                    f"results[{n!r}][{m!r}] must be {{'mean', 'std'}} (optionally "
                    "'n', 'ci95') of finite numbers or null"
                )
                continue
            for k in ("mean", "std", "ci95"):
                v = st.get(k)
                if v is not None and (
                    isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                ):
                    errs.append(f"results[{n!r}][{m!r}][{k!r}] must be a finite number or null")
    if errs:
        raise ConfigError("invalid summary: " + "; ".join(errs))


# ---------------------------------------------------------------------------- outputs
def _csv_text(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    return buf.getvalue()


def write_outputs(out: Path, run: dict[str, Any], results: Sequence[dict[str, Any]]) -> dict:
    trial_rows, route_rows, corridor_rows = [], [], []
    for r in results:
        s = r["spec"]
        base = {k: s[k] for k in SPEC_COLUMNS}
        trial_rows.append({**base, **r["row"], "wall_s": r["wall_s"]})
        for rt in r["routes"]:
            route_rows.append({**base, **rt})
        for c in r.get("corridors", []):  # absent in trial files of older versions
            corridor_rows.append({**base, **c})
    cols = list(SPEC_COLUMNS) + list(METRICS) + ["wall_s"]
    atomic_write_text(out / "trials.csv", _csv_text(trial_rows, cols))
    if route_rows:
        rcols = list(SPEC_COLUMNS) + [
            "route",
            "route_index",
            "aircraft",
            "finished",
            "through_gates",
            *ROUTE_METRICS,
        ]
        atomic_write_text(out / "routes.csv", _csv_text(route_rows, rcols))
    if corridor_rows:
        ccols = list(SPEC_COLUMNS) + ["corridor", "aircraft", "in_corridor_s", "outside_pct"]
        atomic_write_text(out / "corridors.csv", _csv_text(corridor_rows, ccols))
    summary = build_summary(run, results)
    validate_summary(summary)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def evasion_of(cfg: EvalConfig) -> tuple[str, str]:
    """The CBF filter's evasion rule and trigger of a run (``evasion``, ``evade_trigger``):
    the flags, else the defaults of the dynamics profile as :class:`safety.CBFConfig`
    resolves them; ``("bearing", "condition")``, which no filter but ``cbf`` reads, for
    the others."""
    if cfg.filter != "cbf":
        return "bearing", "condition"
    resolved = CBFConfig(
        dynamics=DynamicsConfig.from_profile(cfg.dynamics),
        evasion=cfg.evasion,
        evade_trigger=cfg.evade_trigger,
    )
    return resolved.evasion, resolved.evade_trigger


def spawn_lookahead_of(summary: dict[str, Any]) -> float:
    """The spawn look-ahead (s) a summary's run flew: 0 (the distance check alone) where
    it was not recorded."""
    return float(summary.get("spawn_lookahead_s") or 0.0)


def filter_label(summary: dict[str, Any], gamma: bool = True) -> str:
    """``"none"``, ``"cbf"``, ``"mvp"``; ``"cbf+walls"`` for a run with ``--filter-walls``;
    a CBF run whose evasion rule or trigger is not its dynamics profile's default
    (:data:`safety.cbf_filter.PROFILE_DEFAULTS`) adds them: ``"cbf+bearing"`` with
    ``--evasion bearing`` under ``paper``, ``"cbf+walls+predictive+condition"`` with
    ``--filter-walls --evasion predictive --evade-trigger condition`` (a summary written
    before the trigger was recorded flew ``condition``, before the rule ``bearing``); a
    decay rate set by ``--filter-gamma`` adds ``+gamma<G>`` (``cbf+gamma0.6``; a summary
    written before it was recorded flew :func:`experiments.trials.gamma_written_before`;
    ``gamma=False`` leaves it out); a barrier other than the profile's
    (``--filter-barrier``; :func:`safety.cbf_filter.default_barrier`, a summary written
    before the barrier was recorded flew ``closest_approach``) ends it with ``@<barrier>``
    (``cbf@closest_approach`` under ``paper``, as ``filter_held_out`` writes it)."""
    label = summary["filter"] + ("+walls" if summary.get("filter_walls") else "")
    if summary["filter"] != "cbf":
        return label
    profile = PROFILE_DEFAULTS.get(summary.get("dynamics"), PROFILE_DEFAULTS["paper"])
    for key, plain in (("evasion", "bearing"), ("evade_trigger", "condition")):
        value = summary.get(key, plain)
        if value != profile[key]:
            label += f"+{value}"
    value = filter_gamma_of(summary)
    if gamma and value is not None:
        label += f"+gamma{value:g}"
    barrier = summary.get("filter_barrier", BARRIER_WRITTEN_BEFORE)
    if barrier != profile["barrier"]:
        label += f"@{barrier}"
    return label


def filter_gamma_of(summary: dict[str, Any]) -> float | None:
    """The CBF decay rate a summary's run set (``--filter-gamma``; None: the default), as
    recorded or, for a summary written before it was, as the run flew it."""
    if summary["filter"] != "cbf":
        return None
    return summary.get(
        "filter_gamma", gamma_written_before("cbf", summary.get("dynamics", "paper"))
    )


TABLE_LEGEND = (
    "filter mod%: share of aircraft-steps whose command the filter changed by more than "
    "1% of an actuator range; infeas%: share it could not certify (cbf: QP slack or "
    "brake-and-turn-away; mvp: target speed outside the speed range)"
)
STATS_LEGEND = "mean ± half-width of its 95% confidence interval over trials"


def flow_label(summary: dict[str, Any]) -> str:
    """``adaptive``, or ``adaptive (merge_gap_km 0.15)`` where parameters were set."""
    params = summary.get("flow_parameters") or {}
    shown = ", ".join(f"{k} {v:g}" for k, v in sorted(params.items()))
    return summary.get("flow", "fixed") + (f" ({shown})" if shown else "")


def format_table(summary: dict[str, Any]) -> str:
    """The table ``eval`` prints: paper metrics, the filter's activity, minimum separation."""
    head = (
        f"{'N':>4} {'C%':>12} {'S%':>12} {'speed kt':>12} {'I%':>12} {'filter mod%':>12} "
        f"{'infeas%':>10} {'min sep km':>10}"
    )
    lines = [
        f"{summary['scenario']} | {summary['controller']} | filter {filter_label(summary)} | "
        f"{summary['dynamics']} | het {summary.get('heterogeneous', 0)} | "
        f"flow {flow_label(summary)}"
        + (
            f" | spawn look-ahead {look:g} s"
            if (look := spawn_lookahead_of(summary)) != SPAWN_LOOKAHEAD_S
            else ""
        ),
        head,
    ]
    for message in summary.get("network_warnings") or []:
        lines.insert(1, f"warning: {message}")
    conditions = off_nominal_label(summary.get("off_nominal") or {})
    if conditions:
        lines.insert(1, f"off-nominal: {conditions}")

    def f(st: dict[str, Any] | None, w: int = 12) -> str:
        if st is None or st["mean"] is None:
            return f"{'n/a':>{w}}"
        half = st.get("ci95")
        return (f"{st['mean']:7.2f}" + ("" if half is None else f"±{half:<4.2f}")).rjust(w)

    for n, m in summary["results"].items():
        lines.append(
            f"{n:>4} {f(m['conformance_pct'])} {f(m['completion_pct'])} "
            f"{f(m['avg_speed_kt'])} {f(m['intervention_pct'])} "
            f"{f(m.get('filter_intervention_pct'))} "
            f"{f(m.get('filter_infeasible_pct'), 10)} {f(m['min_separation_km'], 10)}"
        )
    if (summary.get("off_nominal") or {}).get("noncoop"):
        lines.append("separation by pair (I% exact, min sep km): cooperative | non-cooperative")
        for n, m in summary["results"].items():
            lines.append(
                f"{n:>4} {f(m.get('intervention_exact_coop_pct'))} "
                f"{f(m.get('min_separation_coop_km'), 10)} | "
                f"{f(m.get('intervention_exact_noncoop_pct'))} "
                f"{f(m.get('min_separation_noncoop_km'), 10)}"
            )
    lines.append(STATS_LEGEND)
    if summary["filter"] != "none":
        lines.append(TABLE_LEGEND)
    return "\n".join(lines)


# ---------------------------------------------------------------------------- entry
def run_eval(cfg: EvalConfig, log: Any = print) -> dict[str, Any]:
    """Plan, run (resuming), and write everything; returns the summary."""
    specs, run = plan_specs(cfg)
    out = Path(cfg.out)
    check_run_dir(out, run)
    atomic_write_text(out / "run.json", json.dumps(json_safe(run), indent=1) + "\n")
    store = TrialStore(out)
    have, todo = store.split(specs)
    if cfg.controller is None and run["controller"] == "rule":
        log("note: no shipped learned policy yet; using --controller rule")
    workers = cfg.workers or cpu_count()
    if have:
        log(f"resuming: {len(have)} of {len(specs)} trials already done in {out}")
    t0 = time.perf_counter()
    run_trials(
        todo,
        workers=workers,
        backend=cfg.backend,
        address=cfg.address,
        episode_dir=str(out / "episodes"),
        on_result=store.save,
        progress=cfg.progress,
    )
    elapsed = time.perf_counter() - t0
    results = []
    for s in specs:
        r = store.load(s)
        if r is None:  # pragma: no cover - the store was changed behind our back
            raise ConfigError(f"trial {s.key} has no result in {store.dir}")
        results.append(r)
    summary = write_outputs(out, run, results)
    timing = {
        "elapsed_s": elapsed,
        "trials_run": len(todo),
        "trials_resumed": len(have),
        "workers": workers,
        "backend": cfg.backend,
        "trial_wall_s_total": float(sum(r["wall_s"] for r in results)),
    }
    atomic_write_text(out / "timing.json", json.dumps(timing, indent=1) + "\n")
    return summary


def main(args: argparse.Namespace) -> int:
    cfg = EvalConfig.from_namespace(args)
    summary = run_eval(cfg)
    print(format_table(summary))
    print(f"wrote {Path(cfg.out) / 'summary.json'}")
    return 0
