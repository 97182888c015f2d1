"""Shared machinery of the ablation scripts: two ``eval`` runs with matched seeds.

Both arms use the same base seed, so trial ``k`` at ``N`` aircraft has the same seed (same
traffic draw: slow aircraft, routes) in both; only the ablated setting differs. Each arm is
an ordinary eval folder under ``--out`` (resumable, readable by ``layered-atm report``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments import evaluate
from layered_atm.validation import ConfigError

ROWS = ("conformance_pct", "completion_pct", "avg_speed_kt", "intervention_pct",
        "intervention_exact_pct", "min_separation_km", "nmac_count", "filter_intervention_pct",
        "travel_time_ratio", "throughput_peak_per_min")


def base_parser(name: str, doc: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m experiments.ablations.{name}", description=doc)
    p.add_argument("--scenario", default="merge")
    p.add_argument("--agents", type=int, nargs="+", default=[10, 20])
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--episode-s", type=float, default=None)
    p.add_argument("--dynamics", choices=("paper", "authors_code"), default="paper")
    p.add_argument("--spawn", choices=("metered", "queue"), default="metered")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", default=f"runs/ablations/{name}")
    p.add_argument("--no-progress", action="store_true")
    return p


def eval_namespace(args: argparse.Namespace, out: Path, **overrides: Any) -> argparse.Namespace:
    ns = argparse.Namespace(
        scenario=args.scenario, agents=args.agents, trials=args.trials, filter="cbf",
        filter_walls=False,
        controller=getattr(args, "controller", None), policy=getattr(args, "policy", None),
        heterogeneous=getattr(args, "heterogeneous", None), dynamics=args.dynamics,
        spawn=args.spawn, route_assignment="round_robin", episode_s=args.episode_s,
        seed=args.seed, workers=args.workers, backend="local", address=None, nmac_km=0.1,
        save_episodes=1, no_progress=args.no_progress, out=str(out),
    )
    for k, v in overrides.items():
        setattr(ns, k, v)
    return ns


def _fmt(st: dict[str, Any] | None) -> str:
    if not st or st.get("mean") is None:
        return "n/a"
    return f"{st['mean']:.3g} ± {st['std']:.2g}"


def comparison_table(label_a: str, a: dict[str, Any], label_b: str, b: dict[str, Any]) -> str:
    lines = [f"| N | metric | {label_a} | {label_b} | {label_b} - {label_a} |",
             "|---|---|---|---|---|"]
    for n in a["results"]:
        ra, rb = a["results"][n], b["results"].get(n, {})
        for m in ROWS:
            sa, sb = ra.get(m), rb.get(m)
            if sa and sb and sa["mean"] is not None and sb["mean"] is not None:
                d = f"{sb['mean'] - sa['mean']:+.3g}"
            else:
                d = "n/a"
            lines.append(f"| {n} | {m} | {_fmt(sa)} | {_fmt(sb)} | {d} |")
    return "\n".join(lines)


def compare(args: argparse.Namespace, label_a: str, over_a: dict[str, Any], label_b: str,
            over_b: dict[str, Any]) -> str:
    out = Path(args.out)
    a = evaluate.run_eval(eval_namespace(args, out / label_a, **over_a), log=lambda *_: None)
    b = evaluate.run_eval(eval_namespace(args, out / label_b, **over_b), log=lambda *_: None)
    table = comparison_table(label_a, a, label_b, b)
    head = (f"# Ablation: {label_a} vs {label_b} - {args.scenario}, trials {args.trials}, "
            f"seed {args.seed} (matched)\n")
    text = head + "\n" + table + "\n"
    (out / "comparison.md").write_text(text)
    return text


def run_main(fn: Any, argv: Sequence[str] | None = None) -> int:
    try:
        print(fn(argv))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
