"""``layered-atm capacity``: throughput, delay and safety of a network against its demand.

Demand is aircraft per minute into the network, ``R``. Each entry point meters its
aircraft at ``metering_interval_s = 60 E / R`` (``E`` entry points), so ``R`` is the rate
at which aircraft are due while every entry point still has aircraft to send (on a
network whose routes start unevenly at its entry points, an entry point with more
aircraft goes on alone at ``R / E`` after the others are done). The flow layer
(``--flow``, :mod:`layered_atm.flow`) then decides the releases.

Per rate, ``--trials`` episodes of ``--agents`` aircraft (the trials of ``eval``, with the
same seeds at every rate) give, as mean ± the half-width of the 95% confidence interval
over trials (:func:`experiments.evaluate.trial_stats`):

* ``throughput_per_min``: steady-state exits per minute (over the middle half of the
  exits, :func:`layered_atm.flow_metrics.steady_throughput_per_min`);
* ``entry_delay_mean_s``: mean wait before the entry point (release less demand time);
* ``completion_pct`` (S%), ``conformance_pct`` (C%), ``intervention_exact_pct`` (I%,
  separation checked exactly between steps);
* ``min_separation_km``: the least distance between two aircraft in the air, the least
  over the trials (and its mean);
* beside them, the 60 s windowed throughput's peak (``peak_per_min``), the peak of its
  bound (``bound_peak_per_min``: no aircraft exits before its fastest possible flight
  from its spawn, a bound by construction) and of the paper's 175 kt free-flow curve
  (``reference_peak_per_min``: every aircraft exiting at its spawn time plus its
  free-flow time at 175 kt; a reference, not a bound: aircraft held before their entry
  and then bunched exit closer together than that), means over trials
  (:mod:`layered_atm.metrics`). The capacity is a steady-state rate, so it lies below
  the windowed peaks.

The **saturation point** is marked two ways: the throughput peak (the rate whose mean
throughput is highest; that throughput is the measured ``capacity_per_min``) and the
first loss of separation (the lowest rate at which some trial's minimum separation falls
below the separation). The episode length per rate is ``eval``'s default
(:func:`experiments.evaluate.default_episode_s`) for that metering interval and flow
layer, long enough for every aircraft to get in and finish.

Outputs under ``--out DIR``: ``rate_<R>/trials/*.json`` (the resume store, one folder per
rate), ``capacity.csv`` (one row per rate), ``capacity.json`` (the settings, the rows, the
saturation point) and ``capacity.png`` (each quantity against demand, the saturation
point marked). An interrupted run resumes; ``layered-atm report DIR`` renders it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from experiments import evaluate
from experiments.eval_config import EvalConfig, add_eval_arguments
from experiments.trials import TrialStore, atomic_write_text, json_safe, run_trials
from layered_atm.config import SPAWN_LOOKAHEAD_S, DynamicsConfig, EnvConfig, TrafficConfig
from layered_atm.flow import FlowConfig
from layered_atm.network import load_network
from layered_atm.validation import ConfigError

# (key in capacity.json rows, trial metric, label, how the trials combine)
QUANTITIES = (
    ("throughput_per_min", "throughput_steady_per_min", "throughput (exits/min)", "mean"),
    ("entry_delay_mean_s", "entry_delay_mean_s", "mean entry delay (s)", "mean"),
    ("completion_pct", "completion_pct", "S%", "mean"),
    ("conformance_pct", "conformance_pct", "C%", "mean"),
    ("intervention_exact_pct", "intervention_exact_pct", "I% exact", "mean"),
    ("min_separation_km", "min_separation_km", "min separation (km)", "min"),
)
# (key in capacity.json rows, trial metric): windowed peaks, means over trials
PEAKS = (
    ("peak_per_min", "throughput_peak_per_min"),
    ("bound_peak_per_min", "throughput_bound_peak_per_min"),
    ("reference_peak_per_min", "throughput_reference_peak_per_min"),
)
CSV_COLUMNS = (
    "rate_per_min",
    "metering_interval_s",
    "episode_s",
    "trials",
    *(f"{k}{s}" for k, *_ in QUANTITIES for s in ("", "_ci95")),
    "min_separation_mean_km",
    *(k for k, _ in PEAKS),
)
CAPACITY_VERSION = 1


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "capacity",
        help="throughput, delay and safety against demand (capacity curve)",
        description=__doc__.split("\n\n")[0],
    )
    add_eval_arguments(
        p,
        (
            "scenario",
            "trials",
            "filter",
            "filter_walls",
            "evasion",
            "evade_trigger",
            "filter_gamma",
            "filter_barrier",
            "controller",
            "policy",
            "heterogeneous",
            "dynamics",
            "traffic_mode",
            "episode_s",
            "seed",
            "workers",
            "out",
            "progress",
            "flow",
            "merge_gap_km",
            "merge_spacing_km",
            "merge_angle_free_deg",
            "spawn_lookahead_s",
        ),
        required=("scenario", "out"),
        trials=3,
    )
    p.add_argument(
        "--rates",
        type=float,
        nargs="+",
        required=True,
        metavar="R",
        help="demands to sweep, aircraft per minute into the network",
    )
    p.add_argument("--agents", type=int, default=40, metavar="N", help="aircraft per episode")
    p.set_defaults(func=main)
    return p


def check_rates(rates: list[float]) -> list[float]:
    """The rates, sorted; ConfigError naming ``--rates`` unless each is finite, > 0 and
    none repeats."""
    for r in rates:
        if not (math.isfinite(r) and r > 0):
            raise ConfigError(f"--rates {r:g}: a demand must be > 0 aircraft per minute")
    if len(set(rates)) != len(rates):
        raise ConfigError(f"--rates {' '.join(f'{r:g}' for r in rates)}: repeated rate")
    return sorted(rates)


def rate_folder(out: Path, rate: float) -> Path:
    return out / f"rate_{rate:g}"


def plan(args: argparse.Namespace) -> tuple[dict[float, list], dict[str, Any]]:
    """The trial specs per rate and the run's settings (``run.json``)."""
    rates = check_rates(list(args.rates))
    if args.agents < 2:
        raise ConfigError(f"--agents {args.agents}: a capacity curve needs at least 2 aircraft")
    cfg = EvalConfig.from_namespace(args, agents=(args.agents,), save_episodes=0)
    network = load_network(cfg.scenario)
    if network.randomized:
        raise ConfigError(
            f"--scenario {cfg.scenario}: the randomized single corridor has no demand"
        )
    if cfg.spawn != "metered":
        raise ConfigError("capacity needs --spawn metered")
    specs, run = evaluate.plan_specs(cfg)
    entries = len(network.entry_corridors)
    base = EnvConfig(
        dynamics=DynamicsConfig.from_profile(cfg.dynamics),
        route_assignment=cfg.route_assignment,
        traffic=TrafficConfig(mode=cfg.traffic_mode),
        flow=FlowConfig(mode=cfg.flow, **run["flow_parameters"]),
    )
    by_rate: dict[float, list] = {}
    episode: dict[str, float] = {}
    for r in rates:
        interval = 60.0 * entries / r
        env = base.with_updates(metering_interval_s=interval)
        ep = cfg.episode_s or evaluate.default_episode_s(network, args.agents, env)
        evaluate.check_memory(args.agents, ep, 1, len(specs))
        by_rate[r] = [
            dataclasses.replace(s, metering_interval_s=interval, episode_s=float(ep)) for s in specs
        ]
        episode[f"{r:g}"] = float(ep)
    run = {**run, "agents_per_episode": args.agents, "entry_points": entries, "episode_s": episode}
    return by_rate, run


def curve_rows(by_rate: dict[float, list], results: dict[float, list]) -> list[dict[str, Any]]:
    """One row per rate (module docstring) from its trial results."""
    rows = []
    for r, specs in by_rate.items():
        res = results[r]
        row: dict[str, Any] = {
            "rate_per_min": r,
            "metering_interval_s": specs[0].metering_interval_s,
            "episode_s": specs[0].episode_s,
            "trials": len(res),
        }
        for key, metric, _, how in QUANTITIES:
            values = [x["row"].get(metric) for x in res]
            st = evaluate.trial_stats(values)
            if how == "min":
                finite = [v for v in values if v is not None and math.isfinite(v)]
                row[key] = min(finite) if finite else None
                row["min_separation_mean_km"] = st["mean"]
                row[f"{key}_ci95"] = None
            else:
                row[key], row[f"{key}_ci95"] = st["mean"], st["ci95"]
        for key, metric in PEAKS:
            row[key] = evaluate.trial_stats([x["row"].get(metric) for x in res])["mean"]
        rows.append(row)
    return rows


def saturation(rows: list[dict[str, Any]], separation_km: float) -> dict[str, Any]:
    """The throughput peak (rate and throughput: the measured capacity) and the first
    rate at which separation was lost (None: kept at every rate)."""
    ok = [r for r in rows if r["throughput_per_min"] is not None]
    peak = max(ok, key=lambda r: r["throughput_per_min"]) if ok else None
    lost = [
        r["rate_per_min"]
        for r in rows
        if r["min_separation_km"] is not None and r["min_separation_km"] < separation_km - 1e-9
    ]
    return {
        "peak_rate_per_min": peak["rate_per_min"] if peak else None,
        "capacity_per_min": peak["throughput_per_min"] if peak else None,
        "first_loss_of_separation_rate_per_min": min(lost) if lost else None,
        "separation_km": separation_km,
    }


def plot_curve(curve: dict[str, Any], path: Path) -> None:
    """``capacity.png``: each quantity against demand, the saturation point marked."""
    from experiments.plots import _plt

    plt = _plt()
    rows = curve["rows"]
    x = [r["rate_per_min"] for r in rows]
    sat = curve["saturation"]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharex=True)
    for ax, (key, _, label, _) in zip(axes.flat, QUANTITIES):
        y = [math.nan if r[key] is None else r[key] for r in rows]
        ax.plot(x, y, "o-", color="tab:blue")
        if key == "throughput_per_min":
            ax.plot(x, x, ":", color="grey", label="throughput = demand")
        if key == "min_separation_km":
            ax.axhline(sat["separation_km"], color="grey", ls=":", label="separation")
        if sat["peak_rate_per_min"] is not None:
            ax.axvline(
                sat["peak_rate_per_min"], color="tab:green", ls="--", label="throughput peak"
            )
        if sat["first_loss_of_separation_rate_per_min"] is not None:
            ax.axvline(
                sat["first_loss_of_separation_rate_per_min"],
                color="tab:red",
                ls="-.",
                label="first loss of separation",
            )
        ax.set_title(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("demand (aircraft/min)")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    h5, l5 = axes.flat[5].get_legend_handles_labels()
    extra = [(h, lab) for h, lab in zip(h5, l5) if lab not in labels]
    fig.legend(
        handles + [h for h, _ in extra],
        labels + [lab for _, lab in extra],
        loc="lower center",
        ncol=4,
    )
    s = curve["settings"]
    fig.suptitle(
        f"{s['network']} - {s['controller']}, filter {s['filter']}, flow {evaluate.flow_label(s)}, "
        f"{s['agents_per_episode']} aircraft, {s['dynamics']} dynamics"
    )
    fig.tight_layout(rect=(0, 0.07, 1, 0.96))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def run_capacity(args: argparse.Namespace, log: Any = print) -> dict[str, Any]:  # noqa: ANN401
    """Plan, run (resuming) and write the curve; returns ``capacity.json``'s content."""
    by_rate, run = plan(args)
    out = Path(args.out)
    evaluate.check_run_dir(out, run)
    atomic_write_text(out / "run.json", json.dumps(json_safe(run), indent=1) + "\n")
    stores = {
        s.metering_interval_s: TrialStore(rate_folder(out, r))
        for r, ss in by_rate.items()
        for s in ss[:1]
    }
    todo = []
    for specs in by_rate.values():
        todo += stores[specs[0].metering_interval_s].split(specs)[1]
    total = sum(len(s) for s in by_rate.values())
    if todo and len(todo) < total:
        log(f"resuming: {total - len(todo)} of {total} trials already done in {out}")
    run_trials(
        todo,
        workers=args.workers or evaluate.cpu_count(),
        on_result=lambda res: stores[res["spec"]["metering_interval_s"]].save(res),
        progress=args.progress,
    )
    results = {}
    for r, specs in by_rate.items():
        store = stores[specs[0].metering_interval_s]
        results[r] = [store.load(s) for s in specs]
        if any(x is None for x in results[r]):  # pragma: no cover - store changed behind us
            raise ConfigError(f"rate {r:g}: trials missing in {store.dir}")
    rows = curve_rows(by_rate, results)
    curve = json_safe(
        {
            "version": CAPACITY_VERSION,
            "settings": run,
            "rows": rows,
            "saturation": saturation(rows, EnvConfig().separation_km),
        }
    )
    atomic_write_text(out / "capacity.json", json.dumps(curve, indent=1) + "\n")
    atomic_write_text(out / "capacity.csv", evaluate._csv_text(rows, CSV_COLUMNS))
    plot_curve(curve, out / "capacity.png")
    return curve


def format_curve(curve: dict[str, Any]) -> str:
    """The curve as a Markdown table, the saturation point below it."""
    s, sat = curve["settings"], curve["saturation"]

    def f(v: Any, d: int) -> str:  # noqa: ANN401
        return "n/a" if v is None else f"{v:.{d}f}"

    lines = [
        f"{s['network']} - {s['controller']} controller, filter {evaluate.filter_label(s)}, "
        f"flow {evaluate.flow_label(s)}, "
        + (
            f"spawn look-ahead {look:g} s, "
            if (look := evaluate.spawn_lookahead_of(s)) != SPAWN_LOOKAHEAD_S
            else ""
        )
        + f"{s['agents_per_episode']} aircraft, {s['dynamics']} dynamics, "
        f"{s['traffic']} traffic, {s['trials']} trials per rate",
        "",
        "| demand /min | throughput /min | mean entry delay s | S% | C% | I% exact | "
        "min sep km (least) | 60 s peak / bound / 175 kt ref. |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in curve["rows"]:
        lines.append(
            f"| {r['rate_per_min']:g} | {f(r['throughput_per_min'], 2)} | "
            f"{f(r['entry_delay_mean_s'], 1)} | {f(r['completion_pct'], 1)} | "
            f"{f(r['conformance_pct'], 1)} | {f(r['intervention_exact_pct'], 2)} | "
            f"{f(r['min_separation_km'], 3)} | {f(r.get('peak_per_min'), 1)} / "
            f"{f(r.get('bound_peak_per_min'), 1)} / {f(r.get('reference_peak_per_min'), 1)} |"
        )
    lost = sat["first_loss_of_separation_rate_per_min"]
    lines += [
        "",
        f"Capacity (throughput peak): {f(sat['capacity_per_min'], 2)} exits/min at "
        f"{f(sat['peak_rate_per_min'], 2)} aircraft/min demand; first loss of separation: "
        + ("none up to the highest demand" if lost is None else f"at {lost:g} aircraft/min"),
    ]
    return "\n".join(lines)


def capacity_md(
    curves: Sequence[tuple[str, dict[str, Any]]], link: Callable[[str], str] = str
) -> str:
    """The report's Capacity curves section: per ``(folder, curve)`` its table, saturation
    point and figure (``link`` maps a path relative to the report's input folder)."""
    parts = [
        "## Capacity curves\n\nPer demand (aircraft per minute into the network): "
        "steady-state throughput (exits/min over the middle half of the exits), mean "
        "entry delay, S%, C%, I% exact (means over trials) and the least minimum "
        "separation over trials (`layered-atm capacity`); the last column: the peaks of the "
        "60 s windowed throughput, of its bound (a bound by construction) and of the 175 kt "
        "free-flow curve (a reference, not a bound).\n"
    ]
    for folder, curve in curves:
        parts.append(f"### {folder}\n\n{format_curve(curve)}\n")
        parts.append(f"![capacity curve]({link(f'{folder}/capacity.png')})\n")
    return "\n".join(parts)


def read_curves(root: Path) -> list[tuple[Path, dict[str, Any]]]:
    """``(folder, capacity.json content)`` of every capacity run at or below ``root``; a
    file that cannot be read is skipped with a warning."""
    out = []
    for p in sorted(Path(root).rglob("capacity.json")):
        try:
            d = json.loads(p.read_text())
            if not (isinstance(d, dict) and {"settings", "rows", "saturation"} <= set(d)):
                raise ValueError("not a capacity curve")
        except (OSError, ValueError) as exc:
            print(f"warning: skipping {p}: {exc}", file=sys.stderr)
            continue
        out.append((p.parent, d))
    return out


def main(args: argparse.Namespace) -> int:
    curve = run_capacity(args)
    print(format_curve(curve))
    print(f"wrote {Path(args.out) / 'capacity.json'}")
    return 0
