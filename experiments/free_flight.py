"""Free-flight bound: one aircraft alone on each route, flown by the rule-based controller.

The average speed of a lone aircraft is the bound against which speed results of a
network are read: ``avg_speed_kt`` over its corridor traversal (first entry gate to final
goal, the paper's average speed as :mod:`layered_atm.metrics` defines it), and
``avg_speed_from_spawn_kt`` over its whole flight, from its 60 kt start at the approach
point (which includes the acceleration). Under the ``paper`` profile the combined
network's sharp junctions cap them well below 175 kt. Each route's length is given as the
polyline through its gate centres (``centerline_km``, the paper's shortest distance) and
as the shortest path through its gates (``shortest_km``), first entry gate to last exit
gate.

    python -m experiments.free_flight [--scenario combined] [--dynamics paper authors_code]
"""

from __future__ import annotations

import argparse

import numpy as np

from controllers.rule_based import RuleBasedController
from layered_atm.config import DYNAMICS_PROFILES, DynamicsConfig, EnvConfig
from layered_atm.flow_metrics import travel_time_s
from layered_atm.metrics import episode_metrics
from layered_atm.network import Network, load_network
from layered_atm.rollout import run_episode
from layered_atm.stack import Stack

COLUMNS = (
    ("route", "route", "{}"),
    ("centerline_km", "centreline km", "{:.2f}"),
    ("shortest_km", "shortest km", "{:.2f}"),
    ("completion_pct", "S%", "{:.0f}"),
    ("conformance_pct", "C%", "{:.1f}"),
    ("avg_speed_kt", "speed kt", "{:.1f}"),
    ("avg_speed_from_spawn_kt", "speed from spawn kt", "{:.1f}"),
    ("travel_time_s", "travel time s", "{:.0f}"),
)


def free_flight(
    network: Network, dynamics: DynamicsConfig, episode_s: float = 900.0
) -> list[dict[str, float | str]]:
    """Per route: its centreline and shortest length (km), completion, conformance,
    average speed over the traversal and from spawn (kt), travel time (s, spawn to goal;
    NaN when it did not finish)."""
    cfg = EnvConfig(dynamics=dynamics, episode_s=episode_s)
    rows: list[dict[str, float | str]] = []
    for r, name in enumerate(network.route_names):
        stack = Stack(RuleBasedController(dynamics))
        rec, _ = run_episode(network, stack, 1, cfg, seed=0, route_ids=np.array([r]))
        m = episode_metrics(rec)
        rows.append(
            {
                "route": name,
                "centerline_km": network.route_length_km(r),
                "shortest_km": network.shortest_route_km(r),
                **{
                    k: m[k]
                    for k in (
                        "completion_pct",
                        "conformance_pct",
                        "avg_speed_kt",
                        "avg_speed_from_spawn_kt",
                    )
                },
                "travel_time_s": float(travel_time_s(rec)[0]),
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
    print("| profile | " + " | ".join(label for _, label, _ in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for prof in args.dynamics:
        for row in free_flight(net, DynamicsConfig.from_profile(prof)):
            cells = (prof, *(fmt.format(row[k]) for k, _, fmt in COLUMNS))
            print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
