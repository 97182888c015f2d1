"""Ablation: the flow layer on held-out merges (networks not in the repository).

Flies both controllers with the CBF filter on ``--merges`` randomly drawn merges per seed
(:func:`layered_atm.junction_chains.junction_merges`: two or three streams onto one
trunk) with ``--agents`` aircraft, under the ``fixed`` and the ``adaptive`` flow layer
(:mod:`layered_atm.flow`), at each demand of ``--rates`` (aircraft per minute into the
network; each entry point meters at ``60 E / rate`` s). Per controller, flow layer and
demand: mean C%, S%, steady-state throughput and entry delay, the least minimum
separation over the episodes and the number of episodes below the 0.15 km standard.
Episode lengths as ``eval`` chooses them (:func:`experiments.evaluate.default_episode_s`).

    python -m experiments.ablations.flow_held_out [--rates 6 24] [--merges 8] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from experiments.eval_config import FLOW_PARAMETERS, add_eval_arguments, flow_parameters
from experiments.trials import atomic_write_text, json_safe
from layered_atm.config import SEPARATION_KM, SPAWN_LOOKAHEAD_S
from layered_atm.validation import ConfigError

HELD_OUT_SEED = 2026
FLOWS = ("fixed", "adaptive")
CONTROLLERS = ("rule", "marl")


def compare_flows(
    merges: int = 8,
    seed: int = HELD_OUT_SEED,
    agents: int = 40,
    rates: tuple[float, ...] = (6.0, 24.0),
    adaptive: dict[str, float] | None = None,
    evasion: str | None = None,
    evade_trigger: str | None = None,
    spawn_lookahead_s: float = SPAWN_LOOKAHEAD_S,
    filter_gamma: float | None = None,
    filter_barrier: str | None = None,
) -> dict[str, Any]:
    """Every controller and flow layer on the same held-out merges (module docstring);
    ``adaptive`` sets :class:`~layered_atm.flow.FlowConfig` parameters of the adaptive
    flow for both controllers (km; the others each controller's,
    :data:`~layered_atm.flow.ADMISSION_DEFAULTS`); ``evasion``, ``evade_trigger`` and
    ``filter_gamma`` (its ``gamma``) those of the CBF filter (None: the dynamics
    profile's defaults), ``filter_barrier`` its separation barrier (None:
    the dynamics profile's); ``spawn_lookahead_s`` the metered entry's look-ahead
    (:class:`~layered_atm.config.EnvConfig`)."""
    from controllers import RuleBasedController, load_policy
    from experiments.evaluate import default_episode_s
    from layered_atm import Stack
    from layered_atm.config import EnvConfig, TrafficConfig
    from layered_atm.flow import FlowConfig
    from layered_atm.flow_metrics import entry_delays_s, steady_throughput_per_min
    from layered_atm.junction_chains import junction_merges
    from layered_atm.metrics import episode_metrics
    from layered_atm.rollout import RowPaddedPolicy, run_episodes
    from layered_atm.traffic import plan_episodes
    from safety import CBFConfig, CBFFilter

    if merges < 1 or agents < 2:
        raise ConfigError(f"--merges {merges} must be >= 1 and --agents {agents} >= 2")
    if not rates or min(rates) <= 0:
        raise ConfigError(f"--rates {list(rates)}: demands must be > 0 aircraft per minute")
    admission = {ctl: FlowConfig.adaptive_for(ctl, **(adaptive or {})) for ctl in CONTROLLERS}
    env0 = EnvConfig(traffic=TrafficConfig(mode="stochastic"), spawn_lookahead_s=spawn_lookahead_s)
    env0.validate()
    filt = CBFFilter(
        CBFConfig(
            dynamics=env0.dynamics,
            evasion=evasion,
            evade_trigger=evade_trigger,
            gamma=filter_gamma,
            barrier=filter_barrier,
        )
    )
    policies = {
        "rule": RuleBasedController(env0.dynamics),
        "marl": RowPaddedPolicy(load_policy("default")),
    }
    nets = junction_merges(merges, seed)
    out: dict[str, Any] = {
        "merges": merges,
        "seed": seed,
        "agents": agents,
        "flow_parameters": {
            ctl: {n: getattr(flow, n) for n in FLOW_PARAMETERS} for ctl, flow in admission.items()
        },
        "evasion": filt.config.evasion,
        "evade_trigger": filt.config.evade_trigger,
        "filter_gamma": filt.config.gamma,
        "filter_barrier": filt.config.barrier,
        "spawn_lookahead_s": spawn_lookahead_s,
        "results": {},
    }
    for ctl in CONTROLLERS:
        for flow in FLOWS:
            for rate in rates:
                rows = []
                for k, net in enumerate(nets):
                    interval = 60.0 * len(net.entry_corridors) / rate
                    env = env0.with_updates(
                        metering_interval_s=interval,
                        flow=admission[ctl] if flow == "adaptive" else FlowConfig(mode=flow),
                    )
                    env = env.with_updates(episode_s=default_episode_s(net, agents, env))
                    ((rec, _),) = run_episodes(
                        net, Stack(policies[ctl], filt), agents, env, seeds=[seed + k]
                    )
                    rec.demand_time_s = plan_episodes(net, agents, [env], [seed + k]).spawn_time[0]
                    rows.append(
                        {
                            **episode_metrics(rec),
                            "throughput_steady_per_min": steady_throughput_per_min(rec),
                            "entry_delay_mean_s": float(np.nanmean(entry_delays_s(rec))),
                        }
                    )
                sep = np.array([r["min_separation_km"] for r in rows])
                out["results"][f"{ctl}/{flow}/{rate:g}"] = {
                    **{
                        key: float(np.nanmean([r[key] for r in rows]))
                        for key in (
                            "conformance_pct",
                            "completion_pct",
                            "throughput_steady_per_min",
                            "entry_delay_mean_s",
                        )
                    },
                    "min_separation_km": float(sep.min()),
                    "episodes_below_separation": int((sep < SEPARATION_KM - 1e-9).sum()),
                    "episodes": len(rows),
                }
    return out


def markdown(res: dict[str, Any]) -> str:
    lines = [
        f"Held-out merges: {res['merges']} (seed {res['seed']}), {res['agents']} aircraft, "
        f"CBF filter ({res['filter_barrier']}), paper dynamics; adaptive: "
        + "; ".join(
            f"{ctl} " + ", ".join(f"{k} {v:g}" for k, v in sorted(params.items()))
            for ctl, params in res["flow_parameters"].items()
        ),
        "",
        "| controller / flow / demand per min | C% | S% | throughput /min | entry delay s "
        "| min sep km | episodes below 0.15 km |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, r in res["results"].items():
        lines.append(
            f"| {label} | {r['conformance_pct']:.1f} | {r['completion_pct']:.1f} | "
            f"{r['throughput_steady_per_min']:.2f} | {r['entry_delay_mean_s']:.1f} | "
            f"{r['min_separation_km']:.3f} | {r['episodes_below_separation']} / "
            f"{r['episodes']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.ablations.flow_held_out", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--merges", type=int, default=8, help="held-out merges (default 8)")
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED)
    ap.add_argument("--agents", type=int, default=40)
    ap.add_argument("--rates", type=float, nargs="+", default=[6.0, 24.0], metavar="R")
    ap.add_argument("--out", default=None, metavar="FILE", help="also write the results (JSON)")
    add_eval_arguments(
        ap,
        (
            *FLOW_PARAMETERS,
            "evasion",
            "evade_trigger",
            "filter_gamma",
            "filter_barrier",
            "spawn_lookahead_s",
        ),
    )
    args = ap.parse_args(argv)
    try:
        res = compare_flows(
            args.merges,
            args.seed,
            args.agents,
            tuple(args.rates),
            flow_parameters(args),
            evasion=args.evasion,
            evade_trigger=args.evade_trigger,
            filter_gamma=args.filter_gamma,
            filter_barrier=args.filter_barrier,
            spawn_lookahead_s=args.spawn_lookahead_s,
        )
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        atomic_write_text(Path(args.out), json.dumps(json_safe(res), indent=1) + "\n")
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
