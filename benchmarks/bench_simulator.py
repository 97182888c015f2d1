"""Simulator throughput: prints agent-steps per second.

(a) batched: E episodes x 5 aircraft of `single` (autoreset), constant full-throttle
    command (the policy's cost is excluded; the step includes dynamics, separation
    checks, corridor frame, rewards and observations);
(b) one 450 s, 40-aircraft `combined` episode flown by the rule-based controller
    (controller included), per dynamics profile.

For scale: the authors' simulator runs ~1,000 agent-steps/s at 10 aircraft,
~500 at 40, and ~38 s for a 450 s, 40-aircraft combined episode on a 2-core machine.
Targets: (a) >= 1e6 agent-steps/s at 256 x 5 and >= 2e6 at 1024 x 5; (b) < 0.4 s.

    python benchmarks/bench_simulator.py [--steps 300] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controllers.rule_based import RuleBasedController
from layered_atm import BatchedCorridorSim, DynamicsConfig, EnvConfig, Stack, load_network
from layered_atm.kernels import warm_up
from layered_atm.rollout import run_episode


def batched(num_envs: int, steps: int) -> float:
    sim = BatchedCorridorSim(load_network("single"), 5, num_envs, seed=0)
    action = np.zeros((num_envs, 5, 2))
    action[..., 1] = 2.0
    sim.step(action)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(action)
    return steps * num_envs * 5 / (time.perf_counter() - t0)


def combined_episode(profile: str) -> tuple[float, int]:
    dyn = DynamicsConfig.from_profile(profile)
    cfg = EnvConfig(dynamics=dyn, episode_s=450.0)
    stack = Stack(RuleBasedController(dyn))
    net = load_network("combined")
    t0 = time.perf_counter()
    rec, _ = run_episode(net, stack, 40, cfg, seed=0)
    return time.perf_counter() - t0, int(rec.active.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    warm_up()
    batched(8, 2)
    print("(a) batched single corridor, 5 aircraft per episode (best of repeats)")
    for e in (256, 1024):
        best = max(batched(e, args.steps) for _ in range(args.repeats))
        print(f"    {e:5d} episodes x 5: {best:12,.0f} agent-steps/s")
    print("(b) combined network, 40 aircraft, 450 s, rule-based controller (best of repeats)")
    combined_episode("paper")
    for profile in ("paper", "authors_code"):
        runs = [combined_episode(profile) for _ in range(args.repeats)]
        sec, agent_steps = min(runs)
        rate = agent_steps / sec
        print(f"    {profile:12s}: {sec:6.3f} s per episode  ({rate:10,.0f} agent-steps/s)")


if __name__ == "__main__":
    main()
