"""Free-flight bound: one aircraft alone on each route, flown by the rule-based controller.

The average speed of a lone aircraft (from its 60 kt start at the approach point to its
final goal) is the bound against which speed results of a network are read: under the
``paper`` profile the combined network's sharp junctions cap it well below 175 kt.

    python -m experiments.free_flight [--scenario combined] [--dynamics paper authors_code]
"""

from __future__ import annotations

import argparse

import numpy as np

from controllers.rule_based import RuleBasedController
from layered_atm.config import DYNAMICS_PROFILES, DynamicsConfig, EnvConfig
from layered_atm.metrics import episode_metrics
from layered_atm.network import Network, load_network
from layered_atm.rollout import run_episode
from layered_atm.stack import Stack


def _travel_time_s(rec, dt_s: float) -> float:
    if rec.finish_step[0] < 0:
        return float("nan")
    return float((rec.finish_step[0] - rec.spawn_step[0]) * dt_s)


def free_flight(network: Network, dynamics: DynamicsConfig, episode_s: float = 900.0) -> list[dict]:
    """Per route: completion, conformance, average speed (kt), travel time (s)."""
    cfg = EnvConfig(dynamics=dynamics, episode_s=episode_s)
    rows = []
    for r, name in enumerate(network.route_names):
        stack = Stack(RuleBasedController(dynamics))
        rec, _ = run_episode(network, stack, 1, cfg, seed=0, route_ids=np.array([r]))
        m = episode_metrics(rec)
        rows.append(
            {
                "route": name,
                "shortest_km": network.route_length_km(r),
                "completion_pct": m["completion_pct"],
                "conformance_pct": m["conformance_pct"],
                "avg_speed_kt": m["avg_speed_kt"],
                "travel_time_s": float(rec.finish_step[0] * cfg.dynamics.dt_s)
                if rec.finish_step[0] >= 0
                else float("nan"),
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description="free-flight speed of every route")
    ap.add_argument("--scenario", default="combined")
    ap.add_argument(
        "--dynamics", nargs="+", choices=DYNAMICS_PROFILES, default=list(DYNAMICS_PROFILES)
    )
    args = ap.parse_args()
    net = load_network(args.scenario)
    print("| profile | route | shortest km | S% | C% | avg speed kt | travel time s |")
    print("|---|---|---|---|---|---|---|")
    for prof in args.dynamics:
        for row in free_flight(net, DynamicsConfig.from_profile(prof)):
            cells = (
                prof,
                row["route"],
                f"{row['shortest_km']:.2f}",
                f"{row['completion_pct']:.0f}",
                f"{row['conformance_pct']:.1f}",
                f"{row['avg_speed_kt']:.1f}",
                f"{row['travel_time_s']:.0f}",
            )
            print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
