"""Pair terms of each separation barrier: microseconds per directed pair, compiled C.

The filter's pair terms (h, c_0, Delta_i, dc/du_i: :data:`safety.barriers.PAIR_OUT`) of
every barrier of :data:`safety.barriers.BARRIERS`, over the same random pairs (positions
in a 2 km square, speeds 31-90 m/s, any headings; for the routed barriers once without routes
and once with every aircraft following a route that turns by up to 86 deg within 0-2.5
km), as the filter evaluates them (casadi's common-subexpression elimination,
:data:`safety.barriers.CSE`) and, side by side in the same run, the same function without
it. Each figure is the best of ``--repeats`` interleaved rounds.

    python benchmarks/bench_barrier_terms.py [--pairs 3000] [--repeats 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from layered_atm.config import DynamicsConfig
from safety import CBFConfig, barriers
from safety.barriers import BARRIERS, ROUTE_DIM, BarrierModel, get_barrier_model


def plain_model(name: str) -> BarrierModel:
    """The barrier's model with its functions built without common-subexpression
    elimination."""
    cse, barriers.CSE = barriers.CSE, {}
    try:
        return BarrierModel(name, backend="compiled")
    finally:
        barriers.CSE = cse


def random_pairs(n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """States x_i, x_j (n, 4) and linearisation points u_bar (n, 2)."""

    def states() -> np.ndarray:
        return np.column_stack(
            (rng.uniform(-1e3, 1e3, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(31, 90, n))
        )

    x, y = states(), states()
    u = np.column_stack((rng.uniform(-0.075, 0.075, n), rng.uniform(-1.0, 2.0, n)))
    return x, y, u


def turning_routes(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A route (:data:`safety.barriers.ROUTE_DIM`) per state: along its heading, then a turn
    of up to 86 deg through a gate beyond the corridor's end."""
    n = len(s)
    axis = np.column_stack((np.cos(s[:, 2]), np.sin(s[:, 2])))
    turn = s[:, 2] + rng.uniform(-1.5, 1.5, n)
    nxt = np.column_stack((np.cos(turn), np.sin(turn)))
    entry = s[:, :2] - rng.uniform(-200, 1500, (n, 1)) * axis
    length = rng.uniform(800, 2500, n)
    gate = entry + length[:, None] * axis + rng.uniform(0, 300, (n, 1)) * nxt
    return np.column_stack((np.ones(n), entry, axis, length, gate, nxt))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    x, y, u = random_pairs(args.pairs, rng)
    routes = {
        "no routes": (np.zeros((args.pairs, ROUTE_DIM)),) * 2,
        "turning routes": (turning_routes(x, rng), turning_routes(y, rng)),
    }
    prm = CBFConfig(dynamics=DynamicsConfig.from_profile("paper")).barrier_params()
    print(f"barrier pair terms, {args.pairs} random pairs, best of {args.repeats} rounds")
    print(
        f"  {'barrier':18s} {'routes':15s} {'instr.':>7s} {'plain':>7s} {'us/pair':>8s}"
        f" {'plain us':>9s} {'speed-up':>9s}"
    )
    for name in BARRIERS:
        model = get_barrier_model(name, backend="compiled")
        plain = plain_model(name)
        evaluators = {"cse": model.evaluate_pairs, "plain": plain.evaluate_pairs}
        for label, (ri, rj) in routes.items():
            if not model.route_dim and label != "no routes":
                continue
            z = np.concatenate((x, y, u) + ((ri, rj) if model.route_dim else ()), axis=1)
            best = dict.fromkeys(evaluators, np.inf)
            for _ in range(args.repeats):
                for key, evaluate in evaluators.items():
                    t0 = time.perf_counter()
                    for _ in range(3):
                        evaluate(z, prm)
                    best[key] = min(best[key], (time.perf_counter() - t0) / 3 / args.pairs * 1e6)
            print(
                f"  {name:18s} {label:15s} {model.pair_function.n_instructions():7d}"
                f" {plain.pair_function.n_instructions():7d}"
                f" {best['cse']:8.3f} {best['plain']:9.3f} {best['plain'] / best['cse']:8.2f}x"
            )


if __name__ == "__main__":
    main()
