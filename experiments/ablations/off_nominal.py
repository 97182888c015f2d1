"""Study: the stack in the off-nominal world, each condition at two levels.

For each scenario and each condition of :data:`CONDITIONS` (and the nominal world), one
``eval`` run without and one with the safety filter, matched seeds (trial ``k`` at ``N``
aircraft has the same traffic in every run). Each run is an ordinary eval folder under
``--out`` (``<scenario>/<condition>/<filter>``: resumable, readable by ``layered-atm
report``); the table goes to ``OUT/off_nominal.md``: per run and aircraft count, C%, I%
exact and the exact minimum separation (km, the least over the trials), and for the
non-cooperative rows I% exact and the minimum separation among cooperative aircraft only
and against the non-cooperative one(s). ``--evasion``, ``--evade-trigger`` and
``--filter-gamma`` set the evasion rule, trigger and decay rate of the filter's arm
(default: the dynamics profile's), ``--filter-barrier`` its separation barrier (default:
the dynamics profile's).

Levels (the first is each condition's "first level"): traffic position noise sigma 30 /
100 m (tracked over 5 s, :mod:`layered_atm.perception`, and as received); sensing delay
2 / 5 s (the delayed states moved ahead by their time stamps,
:mod:`layered_atm.perception`, and as they are); neighbour dropout 20 / 50%; commands 3
/ 5 s late (with the aircraft's latency compensation and the neighbours' intents,
:mod:`layered_atm.actuation`, with the compensation predicting the neighbours in
straight flight, and without it); crosswind (from 270 deg, i.e. blowing toward +x) 10 /
20 m/s; gusts of 5 / 10 kt per axis (10 s time constant) on a 10 m/s mean wind; 1 / 2
non-cooperative aircraft flying their route at full speed; 1 / 3 degraded aircraft (half
turn rate, acceleration and braking, 120 kt, declared).
"""

from __future__ import annotations

import csv
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments import evaluate
from experiments.ablations.common import base_parser, run_main
from experiments.eval_config import EvalConfig
from experiments.trials import atomic_write_text
from layered_atm.units import MPS_TO_KT

KT_10MPS = 10.0 * MPS_TO_KT
CONDITIONS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "noise": ({"noise_m": 30.0}, {"noise_m": 100.0}),
    "noise_raw": (
        {"noise_m": 30.0, "track_window_s": 0.0},
        {"noise_m": 100.0, "track_window_s": 0.0},
    ),
    "sensing_delay": ({"sensing_delay_s": 2.0}, {"sensing_delay_s": 5.0}),
    "sensing_delay_raw": (
        {"sensing_delay_s": 2.0, "no_sensing_extrapolation": True},
        {"sensing_delay_s": 5.0, "no_sensing_extrapolation": True},
    ),
    "dropout": ({"dropout": 0.2}, {"dropout": 0.5}),
    "command_delay": ({"command_delay_s": 3.0}, {"command_delay_s": 5.0}),
    "command_delay_no_intent": (
        {"command_delay_s": 3.0, "no_intent_broadcast": True},
        {"command_delay_s": 5.0, "no_intent_broadcast": True},
    ),
    "command_delay_uncompensated": (
        {"command_delay_s": 3.0, "no_delay_compensation": True},
        {"command_delay_s": 5.0, "no_delay_compensation": True},
    ),
    "crosswind": ({"wind_kt": KT_10MPS}, {"wind_kt": 2 * KT_10MPS}),
    "gusts": ({"wind_kt": KT_10MPS, "gust_kt": 5.0}, {"wind_kt": KT_10MPS, "gust_kt": 10.0}),
    "noncoop": ({"noncoop": 1}, {"noncoop": 2}),
    "fault": ({"fault": 1}, {"fault": 3}),
}
FILTER_ARMS = ("none", "cbf")


def cells(conditions: Sequence[str], levels: Sequence[int]) -> list[tuple[str, dict[str, Any]]]:
    """``(label, EvalConfig overrides)`` of the nominal world and each condition level."""
    out = [("nominal", {})]
    for name in conditions:
        for lv in levels:
            out.append((f"{name}_{lv}", CONDITIONS[name][lv - 1]))
    return out


def _stat(res: dict[str, Any], key: str, fmt: str = ".2f") -> str:
    st = res.get(key) or {}
    v = st.get("mean")
    return "n/a" if v is None else format(v, fmt)


def table(rows: list[dict[str, Any]]) -> str:
    """The study's markdown table from the run summaries."""
    lines = [
        "| scenario | N | condition | none: C / I% exact / min sep km | "
        "cbf: C / I% exact / min sep km | cbf filter mod% | cooperative pairs, none / cbf: "
        "I% / min sep | against non-cooperative, none / cbf: I% / min sep |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for n in r["none"]["results"]:
            a, b = r["none"]["results"][n], r["cbf"]["results"].get(n, {})
            sep = r["least"]
            line = (
                f"| {r['scenario']} | {n} | {r['label']} | "
                f"{_stat(a, 'conformance_pct', '.1f')} / "
                f"{_stat(a, 'intervention_exact_pct')} / {sep['none'][n]:.3f} | "
                f"{_stat(b, 'conformance_pct', '.1f')} / "
                f"{_stat(b, 'intervention_exact_pct')} / {sep['cbf'][n]:.3f} | "
                f"{_stat(b, 'filter_intervention_pct', '.1f')} |"
            )
            if r["label"].startswith("noncoop"):
                line += (
                    f" {_stat(a, 'intervention_exact_coop_pct')} / "
                    f"{sep['none_coop'][n]:.3f}; {_stat(b, 'intervention_exact_coop_pct')}"
                    f" / {sep['cbf_coop'][n]:.3f} |"
                    f" {_stat(a, 'intervention_exact_noncoop_pct')} / "
                    f"{sep['none_nc'][n]:.3f}; {_stat(b, 'intervention_exact_noncoop_pct')}"
                    f" / {sep['cbf_nc'][n]:.3f} |"
                )
            else:
                line += " | |"
            lines.append(line)
    return "\n".join(lines)


def _least(out: Path, key: str) -> dict[str, float]:
    """The least of a per-trial value over the trials, per aircraft count (trials.csv)."""
    best: dict[str, float] = {}
    with (out / "trials.csv").open() as f:
        for row in csv.DictReader(f):
            v = row.get(key)
            if v in (None, "", "nan"):
                continue
            n = row["agents"]
            best[n] = min(best.get(n, float("inf")), float(v))
    return best


def run(argv: Sequence[str] | None = None) -> str:
    p = base_parser(
        "off_nominal",
        __doc__,
        ("controller", "policy", "evasion", "evade_trigger", "filter_gamma", "filter_barrier"),
        scenario="merge",
        agents=(20, 40),
        trials=3,
    )
    p.add_argument(
        "--scenarios",
        nargs="+",
        default=["merge", "combined"],
        metavar="NAME",
        help="networks of the study (default: merge combined)",
    )
    p.add_argument(
        "--conditions",
        nargs="+",
        default=list(CONDITIONS),
        choices=list(CONDITIONS),
        metavar="NAME",
        help=f"conditions ({', '.join(CONDITIONS)}; default: all)",
    )
    p.add_argument(
        "--levels", nargs="+", type=int, default=[1, 2], choices=[1, 2], help="levels (1 2)"
    )
    args = p.parse_args(argv)
    base: EvalConfig = EvalConfig.from_namespace(args)
    root = Path(base.out)
    rows = []
    for scenario in args.scenarios:
        for label, over in cells(args.conditions, args.levels):
            row: dict[str, Any] = {"scenario": scenario, "label": label, "least": {}}
            for arm in FILTER_ARMS:
                out = root / scenario / label / arm
                rule = {  # the cbf arm's evasion rule and trigger
                    "evasion": base.evasion if arm == "cbf" else None,
                    "evade_trigger": base.evade_trigger if arm == "cbf" else None,
                    "filter_gamma": base.filter_gamma if arm == "cbf" else None,
                    "filter_barrier": base.filter_barrier if arm == "cbf" else None,
                }
                cfg = replace(base, scenario=scenario, out=str(out), filter=arm, **rule, **over)
                row[arm] = evaluate.run_eval(cfg, log=lambda *_: None)
                row["least"][arm] = _least(out, "min_separation_km")
                row["least"][arm + "_coop"] = _least(out, "min_separation_coop_km")
                row["least"][arm + "_nc"] = _least(out, "min_separation_noncoop_km")
            for key, v in row["least"].items():
                row["least"][key] = {n: v.get(n, float("nan")) for n in row["none"]["results"]}
            rows.append(row)
    head = (
        f"# The stack off-nominal - controller {rows[0]['none']['controller']}, "
        f"dynamics {base.dynamics}, {base.trials} trials per cell, seed {base.seed} "
        "(matched); min sep: least over the trials\n"
    )
    text = head + "\n" + table(rows) + "\n"
    atomic_write_text(root / "off_nominal.md", text)
    return text


if __name__ == "__main__":
    sys.exit(run_main(run))
