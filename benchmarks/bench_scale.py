"""City-scale throughput: ms of wall time per simulated second, 1,000 to 10,000 aircraft.

On the shipped ``city`` network (a 12 x 12-street lattice, 8 lanes per street, 192 entry
points; ``layered_atm.city``) with queue spawn (every aircraft in the air from t = 0,
queued 1.2 km apart behind its entry point; the flow layer meters releases only under
metered spawn), ``paper`` dynamics, deterministic traffic, one episode per count. For
each count N and each stack it flies ``--warm`` steps, then times ``--steps`` steps
(1 s each) of policy + filter + simulator and prints one line per figure::

    N=<n> <stack> ms_per_sim_s=<x>

with stack ``rule`` (the rule-based controller), ``rule+cbf`` (with the CBF filter),
``learned`` (the shipped ``default`` policy through the compiled fast path,
``controllers.fast_actor``) and ``learned+cbf``; then the log-log slope of each stack
from the first to the last count and the peak resident memory of the process. Last, the
40-aircraft ``combined`` episode (450 s, metered spawn) with the learned policy and with
zero commands, timed in the same run.

    python benchmarks/bench_scale.py [--agents 1000 3000 10000] [--steps 20] [--warm 5]
        [--barrier closest_approach|turn_aware|...] [--stacks rule rule+cbf learned learned+cbf]
"""

from __future__ import annotations

import argparse
import math
import resource
import time

import numpy as np

from controllers.fast_actor import FastPolicy
from controllers.policy import load_policy
from controllers.rule_based import RuleBasedController
from layered_atm import BatchedCorridorSim, DynamicsConfig, EnvConfig, Stack, load_network
from layered_atm.kernels import warm_up
from layered_atm.rollout import run_episode
from safety import CBFConfig, CBFFilter

STACKS = ("rule", "rule+cbf", "learned", "learned+cbf")


class ZeroPolicy:
    """Zero commands (the bare simulator)."""

    def act(self, obs) -> np.ndarray:  # noqa: ANN001
        return np.zeros(obs.active.shape + (2,))


def stack_of(name: str, dyn: DynamicsConfig, learned: FastPolicy, barrier: str | None) -> Stack:
    policy = learned if name.startswith("learned") else RuleBasedController(dyn)
    filt = None
    if name.endswith("+cbf"):
        chosen = {} if barrier is None else {"barrier": barrier}
        filt = CBFFilter(CBFConfig(dynamics=dyn, **chosen))
    return Stack(policy, filt)


def ms_per_sim_s(n: int, stack: Stack, cfg: EnvConfig, steps: int, warm: int) -> float:
    """Wall time (ms) per simulated second of ``stack`` flying ``n`` city aircraft."""
    sim = BatchedCorridorSim(load_network("city"), n, 1, config=cfg, seed=0, autoreset=False)
    obs = sim.obs
    for _ in range(warm):
        obs = sim.step(stack.act(obs)).obs
    t0 = time.perf_counter()
    for _ in range(steps):
        obs = sim.step(stack.act(obs)).obs
    return 1e3 * (time.perf_counter() - t0) / (steps * cfg.dynamics.dt_s)


def combined_episode(policy: object, dyn: DynamicsConfig) -> float:
    """Wall time (s) of the 450 s, 40-aircraft combined episode flown by ``policy``."""
    cfg = EnvConfig(dynamics=dyn, episode_s=450.0)
    t0 = time.perf_counter()
    run_episode(load_network("combined"), Stack(policy), 40, cfg, seed=0)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[1000, 3000, 10000])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warm", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3, help="combined episodes per policy")
    ap.add_argument("--barrier", default=None, help="the filter's barrier (default: the profile's)")
    ap.add_argument("--stacks", nargs="+", default=list(STACKS), choices=STACKS)
    args = ap.parse_args()
    warm_up()
    dyn = DynamicsConfig.from_profile("paper")
    cfg = EnvConfig(dynamics=dyn, spawn="queue", episode_s=3600.0)
    learned = FastPolicy(load_policy("default"))
    print("city network, queue spawn, paper dynamics; ms of wall time per simulated second")
    figures: dict[str, list[float]] = {s: [] for s in args.stacks}
    for n in args.agents:
        for name in args.stacks:
            stack = stack_of(name, dyn, learned, args.barrier)
            x = ms_per_sim_s(n, stack, cfg, args.steps, args.warm)
            figures[name].append(x)
            print(f"N={n} {name} ms_per_sim_s={x:.2f}", flush=True)
    if len(args.agents) > 1:
        span = math.log(args.agents[-1] / args.agents[0])
        for name in args.stacks:
            slope = math.log(figures[name][-1] / figures[name][0]) / span
            print(f"slope {args.agents[0]}-{args.agents[-1]} {name} {slope:.2f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak memory {peak:.0f} MiB (resident, whole run)")
    zero = ZeroPolicy()
    combined_episode(learned, dyn)  # warm
    t_learned = min(combined_episode(learned, dyn) for _ in range(args.repeats))
    t_zero = min(combined_episode(zero, dyn) for _ in range(args.repeats))
    print(
        f"combined 40 aircraft 450 s: learned {t_learned:.3f} s, zero commands "
        f"{t_zero:.3f} s, ratio {t_learned / t_zero:.2f} (best of {args.repeats})"
    )


if __name__ == "__main__":
    main()
