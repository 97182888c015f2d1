"""Shared machinery of the ablation scripts: ``eval`` runs with matched seeds.

Every arm uses the same base seed, so trial ``k`` at ``N`` aircraft has the same seed (same
traffic draw: slow aircraft, routes) in all; only the ablated setting differs. Each arm is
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
            "spawn_lookahead_s",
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


def comparison_table(summaries: dict[str, dict[str, Any]]) -> str:
    """One column per arm (``summaries``: label -> summary, in order) and the difference of
    each later arm to the first."""
    labels = list(summaries)
    first = labels[0]
    lines = [
        "| N | metric | "
        + " | ".join(labels)
        + "".join(f" | {b} - {first}" for b in labels[1:])
        + " |",
        "|---|---" + "|---" * (2 * len(labels) - 1) + "|",
    ]
    for n in summaries[first]["results"]:
        rows = [summaries[b]["results"].get(n, {}) for b in labels]
        for m in ROWS:
            stats = [r.get(m) for r in rows]
            diffs = []
            for sb in stats[1:]:
                sa = stats[0]
                ok = sa and sb and sa["mean"] is not None and sb["mean"] is not None
                diffs.append(f"{sb['mean'] - sa['mean']:+.3g}" if ok else "n/a")
            cells = [_fmt(st) for st in stats] + diffs
            lines.append(f"| {n} | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compare_arms(args: argparse.Namespace, arms: dict[str, dict[str, Any]]) -> str:
    """Run every arm (label -> :class:`EvalConfig` fields set on the base config) and return
    the comparison table, also written to ``OUT/comparison.md``."""
    base = base_config(args)
    out = Path(base.out)
    summaries = {
        label: evaluate.run_eval(replace(base, out=str(out / label), **over), log=lambda *_: None)
        for label, over in arms.items()
    }
    head = (
        f"# Ablation: {' vs '.join(arms)} - {args.scenario}, trials {args.trials}, "
        f"seed {args.seed} (matched)\n"
    )
    text = head + "\n" + comparison_table(summaries) + "\n"
    (out / "comparison.md").write_text(text)
    return text


def compare(
    args: argparse.Namespace,
    label_a: str,
    over_a: dict[str, Any],
    label_b: str,
    over_b: dict[str, Any],
) -> str:
    """:func:`compare_arms` with two arms."""
    return compare_arms(args, {label_a: over_a, label_b: over_b})


def run_main(fn: Any, argv: Sequence[str] | None = None) -> int:
    try:
        print(fn(argv))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
