"""``layered-atm simulate``: fly one episode with a controller and print its metrics."""

from __future__ import annotations

import argparse
import json

from controllers.rule_based import RuleBasedController
from layered_atm.config import DYNAMICS_PROFILES, SPAWN_MODES, DynamicsConfig, EnvConfig
from layered_atm.metrics import episode_metrics
from layered_atm.network import load_network
from layered_atm.rollout import run_episode
from layered_atm.stack import Stack
from layered_atm.validation import ConfigError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("simulate", help="fly one episode and print its metrics")
    p.add_argument("--scenario", default="combined", help="built-in network name or YAML path")
    p.add_argument("--agents", type=int, default=40, help="number of aircraft")
    p.add_argument("--controller", choices=["rule"], default="rule")
    p.add_argument("--dynamics", choices=DYNAMICS_PROFILES, default="paper")
    p.add_argument("--spawn", choices=SPAWN_MODES, default="metered")
    p.add_argument("--episode-s", type=float, default=600.0, help="episode length (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.agents < 1:
        raise ConfigError(f"--agents={args.agents} must be >= 1")
    network = load_network(args.scenario)
    dyn = DynamicsConfig.from_profile(args.dynamics)
    cfg = EnvConfig(dynamics=dyn, episode_s=args.episode_s, spawn=args.spawn)
    cfg.validate()
    rec, _ = run_episode(network, Stack(RuleBasedController(dyn)), args.agents, cfg, seed=args.seed)
    m = episode_metrics(rec)
    out = {
        "scenario": network.name,
        "agents": args.agents,
        "controller": args.controller,
        "dynamics": args.dynamics,
        "spawn": args.spawn,
        "seed": args.seed,
        **m,
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(
            f"{network.name}: {args.agents} aircraft, {args.controller} controller, "
            f"{args.dynamics} dynamics, {args.spawn} spawn, seed {args.seed}"
        )
        print(
            f"  C% {m['conformance_pct']:.1f}  S% {m['completion_pct']:.1f}  "
            f"avg speed {m['avg_speed_kt']:.1f} kt  I% {m['intervention_pct']:.2f} "
            f"(exact {m['intervention_exact_pct']:.2f})  min sep {m['min_separation_km']:.3f} km"
        )
    return 0
