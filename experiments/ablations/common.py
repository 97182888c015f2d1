"""Shared machinery of the ablation scripts: two ``eval`` runs with matched seeds.

Both arms use the same base seed, so trial ``k`` at ``N`` aircraft has the same seed (same
traffic draw: slow aircraft, routes) in both; only the ablated setting differs. Each arm is
an ordinary eval folder under ``--out`` (resumable, readable by ``layered-atm report``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments import evaluate
from experiments.eval_config import EvalConfig, add_eval_arguments
from layered_atm.validation import ConfigError

ROWS = (
    "conformance_pct",
    "completion_pct",
    "avg_speed_kt",
    "intervention_pct",
    "intervention_exact_pct",
    "min_separation_km",
    "nmac_count",
    "filter_intervention_pct",
    "travel_time_ratio",
    "throughput_peak_per_min",
)


def base_parser(
    name: str, doc: str, extra: tuple[str, ...] = (), **defaults: Any
) -> argparse.ArgumentParser:  # noqa: ANN401
    """The flags every ablation takes, plus the :class:`EvalConfig` flags ``extra``;
    ``defaults`` override the flags' defaults."""
    p = argparse.ArgumentParser(prog=f"python -m experiments.ablations.{name}", description=doc)
    add_eval_arguments(
        p,
        (
            "scenario",
            "agents",
            "trials",
            "episode_s",
            "dynamics",
            "spawn",
            "seed",
            "workers",
            "out",
            "progress",
            *extra,
        ),
        **{
            "scenario": "merge",
            "agents": (10, 20),
            "trials": 5,
            "out": f"runs/ablations/{name}",
            **defaults,
        },
    )
    return p


def base_config(args: argparse.Namespace) -> EvalConfig:
    """The evaluation both arms start from (the ablated setting is set per arm)."""
    return EvalConfig.from_namespace(args)


def _fmt(st: dict[str, Any] | None) -> str:
    """``mean ± half-width of the 95% confidence interval`` (the mean alone for one trial)."""
    if not st or st.get("mean") is None:
        return "n/a"
    half = st.get("ci95")
    return f"{st['mean']:.3g}" + ("" if half is None else f" ± {half:.2g}")


def comparison_table(label_a: str, a: dict[str, Any], label_b: str, b: dict[str, Any]) -> str:
    lines = [
        f"| N | metric | {label_a} | {label_b} | {label_b} - {label_a} |",
        "|---|---|---|---|---|",
    ]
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


def compare(
    args: argparse.Namespace,
    label_a: str,
    over_a: dict[str, Any],
    label_b: str,
    over_b: dict[str, Any],
) -> str:
    """Run both arms (the base config with ``over_a`` / ``over_b``, EvalConfig fields)
    and return the comparison table, also written to ``OUT/comparison.md``."""
    base = base_config(args)
    out = Path(base.out)
    a = evaluate.run_eval(replace(base, out=str(out / label_a), **over_a), log=lambda *_: None)
    b = evaluate.run_eval(replace(base, out=str(out / label_b), **over_b), log=lambda *_: None)
    table = comparison_table(label_a, a, label_b, b)
    head = (
        f"# Ablation: {label_a} vs {label_b} - {args.scenario}, trials {args.trials}, "
        f"seed {args.seed} (matched)\n"
    )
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
