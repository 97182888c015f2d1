"""Whole-episode cost of the safety filter: wall seconds of one episode per barrier.

The shipped ``default`` policy flies ``--agents`` aircraft on ``--scenario`` (``paper``
dynamics, metered entry, the default episode length) without a filter and with the CBF
filter under each barrier of ``--barriers`` (with and without the pair cull for those
that have one), interleaved: every repeat flies every variant once on the same seed, so
that the machine's drift hits all alike. Prints the median, least and largest time of
each variant over ``--repeats`` (after one warm-up round)::

    python benchmarks/bench_filter_episode.py [--scenario combined] [--agents 40]
        [--repeats 5] [--barriers closest_approach turn_aware]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controllers import load_policy
from layered_atm import DynamicsConfig, EnvConfig, Stack, load_network
from layered_atm.rollout import run_episode
from safety import CBFConfig, CBFFilter
from safety.barriers import BARRIERS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="combined")
    ap.add_argument("--agents", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--barriers", nargs="+", default=["closest_approach", "turn_aware"], choices=list(BARRIERS)
    )
    args = ap.parse_args()
    dyn = DynamicsConfig.from_profile("paper")
    net = load_network(args.scenario)
    policy = load_policy("default")
    variants: dict[str, CBFFilter | None] = {"none": None}
    for b in args.barriers:
        variants[b] = CBFFilter(CBFConfig(dynamics=dyn, barrier=b))
        if variants[b].culls_pairs:
            variants[f"{b} uncut"] = CBFFilter(CBFConfig(dynamics=dyn, barrier=b, pair_cull=False))
    cfg = EnvConfig(dynamics=dyn)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(args.repeats + 1):
        for name, filt in variants.items():
            t = time.perf_counter()
            run_episode(net, Stack(policy, safety_filter=filt), args.agents, config=cfg, seed=r)
            if r:
                times[name].append(time.perf_counter() - t)
    print(f"{args.scenario}, {args.agents} aircraft, learned default policy, paper dynamics")
    for name, v in times.items():
        print(
            f"{name:24s} episode_s median={np.median(v):.3f} min={min(v):.3f} max={max(v):.3f}"
            f" (n={len(v)})"
        )


if __name__ == "__main__":
    main()
