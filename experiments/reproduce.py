"""``layered-atm reproduce --out DIR``: the paper's whole evaluation into one Markdown report.

All five scenarios (single, merge, double_merge, split_merge, combined) x 10/20/30/40
aircraft x the paper's trial counts (50 for 10-30, 10 for 40) x homogeneous and
heterogeneous traffic (``--heterogeneous 0.3``: round(0.3 N) aircraft at 140 kt, the
paper's "3 of 10") x without and with the CBF filter. Each combination is an ordinary
``eval`` folder ``DIR/<scenario>_<hom|het>_<filter>/`` (so interrupted runs resume); all
trials of all combinations share one process pool. Then every saved episode is plotted
into ``DIR/figures/`` (:mod:`experiments.plots`, one name per run; their list in
``DIR/figures.json``), the times go to ``DIR/timing.json``, and ``DIR/report.md`` (+
``.tex``) is written by :func:`experiments.report.write_report`: the tables, the paper's
Figs. 7-8 and every figure, the timing. ``layered-atm report DIR`` rewrites the same
report.

Metered entry follows the paper's rule, the distance check alone (``--spawn-lookahead-s``
0 by default here; ``eval``'s default holds releases 10 s ahead).

``--quick`` runs a reduced version (10 and 20 aircraft, 2 trials each, figures of the
combined network only) to check the pipeline in under a minute.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from experiments import evaluate, plots, report
from experiments.eval_config import FILTERS, EvalConfig, add_eval_arguments, parse_heterogeneous
from experiments.trials import (
    TrialSpec,
    TrialStore,
    atomic_write_text,
    progress_bar,
    run_pool,
    run_trial,
)

SCENARIOS = ("single", "merge", "double_merge", "split_merge", "combined")
TRAFFIC = ("hom", "het")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "reproduce",
        help="the paper's whole evaluation into one report",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument(
        "--quick", action="store_true", help="reduced run: 10 and 20 aircraft, 2 trials each"
    )
    p.add_argument("--scenarios", nargs="+", choices=SCENARIOS, default=list(SCENARIOS))
    p.add_argument("--filters", nargs="+", choices=FILTERS, default=["none", "cbf"])
    p.add_argument("--traffic", nargs="+", choices=TRAFFIC, default=list(TRAFFIC))
    p.add_argument(
        "--heterogeneous",
        default="0.3",
        metavar="K",
        help="slow aircraft in the heterogeneous runs (default 0.3 = 3 of 10)",
    )
    add_eval_arguments(
        p,
        (
            "agents",
            "trials",
            "controller",
            "policy",
            "dynamics",
            "spawn",
            "spawn_lookahead_s",
            "filter_gamma",
            "filter_barrier",
            "seed",
            "workers",
            "progress",
        ),
        agents=None,
        spawn_lookahead_s=0.0,
    )
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=main)
    return p


def base_config(args: argparse.Namespace) -> EvalConfig:
    """The evaluation every run of ``reproduce`` starts from (scenario, filter, traffic
    and folder are set per run)."""
    agents = args.agents or ([10, 20] if args.quick else [10, 20, 30, 40])
    trials = args.trials if args.trials is not None else (2 if args.quick else None)
    return EvalConfig.from_namespace(
        args,
        scenario=SCENARIOS[0],
        out=str(args.out),
        agents=agents,
        trials=trials,
        heterogeneous=None,
    )


def run_config(
    base: EvalConfig, args: argparse.Namespace, scenario: str, traffic: str, filt: str
) -> EvalConfig:
    """The evaluation of one (scenario, traffic, filter) combination, in its own folder."""
    het = parse_heterogeneous(args.heterogeneous) if traffic == "het" else 0.0
    out = Path(args.out) / f"{scenario}_{traffic}_{filt}"
    cbf = filt == "cbf"  # the CBF runs' decay rate and barrier
    return dataclasses.replace(
        base,
        scenario=scenario,
        filter=filt,
        heterogeneous=het,
        out=str(out),
        filter_gamma=base.filter_gamma if cbf else None,
        filter_barrier=base.filter_barrier if cbf else None,
    ).checked()


def run_all(args: argparse.Namespace, log: Any = print) -> dict[str, Any]:
    out = Path(args.out)
    t0 = time.perf_counter()
    base = base_config(args)
    runs = []
    for sc in args.scenarios:  # plan and check everything before writing anything
        for tr in args.traffic:
            for f in args.filters:
                cfg = run_config(base, args, sc, tr, f)
                specs, run = evaluate.plan_specs(cfg)
                d = Path(cfg.out)
                evaluate.check_run_dir(d, run)
                runs.append((d, specs, run, TrialStore(d)))
    for d, _, run, _ in runs:
        atomic_write_text(d / "run.json", json.dumps(run, indent=1, default=str) + "\n")
    todo, owner = [], {}
    for d, specs, _, store in runs:
        _, missing = store.split(specs)
        for s in missing:
            todo.append((s, d))
            owner[(str(d), s.key)] = store
    total = sum(len(r[1]) for r in runs)
    log(f"reproduce: {len(runs)} runs, {total} trials ({total - len(todo)} already done)")
    # one pool for everything; each trial's episode file goes to its own run folder
    by_dir: dict[Path, list] = {}
    for s, d in todo:
        by_dir.setdefault(d, []).append(s)
    workers = args.workers or evaluate.cpu_count()
    t_trials = time.perf_counter()
    flat = [(s, d) for d, ss in by_dir.items() for s in ss]
    _run_mixed(flat, workers, owner, args.progress)
    t_trials = time.perf_counter() - t_trials
    for d, specs, run, store in runs:
        results = [store.load(s) for s in specs]
        evaluate.write_outputs(d, run, results)
    t_plot = time.perf_counter()
    if not args.no_plots:
        # --quick checks the pipeline: the combined network's figures (the paper's) only
        write_figures(
            out, [d for d, _, run, _ in runs if not args.quick or run["network"] == "combined"]
        )
    t_plot = time.perf_counter() - t_plot
    elapsed = time.perf_counter() - t0
    timing = {
        "elapsed_s": elapsed,
        "trials_s": t_trials,
        "plots_s": t_plot,
        "trials_total": total,
        "trials_run": len(todo),
        "workers": workers,
        "quick": bool(args.quick),
    }
    atomic_write_text(out / "timing.json", json.dumps(timing, indent=1) + "\n")
    report.write_report(out)
    return timing


def _gif(summary: dict[str, Any]) -> str:
    """The one animation: combined network, homogeneous, no filter (the paper's Fig. 7)."""
    paper_setting = (
        summary.get("network") == "combined"
        and summary["filter"] == "none"
        and not any((summary.get("num_slow") or {}).values())
    )
    return "first" if paper_setting else "none"


def write_figures(out: Path, dirs: list[Path]) -> None:
    """Every figure of the runs ``dirs`` into ``out/figures`` (named per run,
    :func:`experiments.plots.figure_stem`) and their list into ``out/figures.json``,
    which the report's Figures section is made of."""
    figures = plots.plot_runs(
        dirs, out, out / "figures", gif=_gif, what=f"{str(out / 'figures')!r}"
    )
    plots.write_figure_index(out / "figures.json", figures, out)


def _run_mixed(flat: list, workers: int, owner: dict, progress: bool) -> None:
    """Run trials of several eval folders in one pool (episodes saved per folder)."""
    if not flat:
        return

    def save(res: dict[str, Any], d: Path) -> None:
        owner[(str(d), TrialSpec(**res["spec"]).key)].save(res)

    bar = progress_bar(len(flat), progress)
    try:
        if workers <= 1:
            for s, d in flat:
                save(run_trial(s, str(d / "episodes")), d)
                bar.update(1)
        else:

            def done(res: dict[str, Any], episode_dir: str | None) -> None:
                save(res, Path(episode_dir).parent)
                bar.update(1)

            run_pool([(s, str(d / "episodes")) for s, d in flat], workers, done)
    finally:
        bar.close()


def main(args: argparse.Namespace) -> int:
    timing = run_all(args)
    print(f"wrote {Path(args.out) / 'report.md'} in {timing['elapsed_s']:.0f} s")
    return 0
