"""The paper's tables next to ours from ``reproduce`` folders: ``docs/reproduction.md``.

    python -m experiments.reproduction_doc RUN_PAPER RUN_AUTHORS --out docs/reproduction.md

Each ``RUN`` is the folder of one ``layered-atm reproduce`` (one setting: controller,
policy, dynamics, spawn, seed), typically one with ``--dynamics paper`` and one with
``--dynamics authors_code --spawn queue``. The document has, for every network, both
filters and both traffic mixes found in them, one row per aircraft count and source: the
paper's number first, then each folder's ``mean ± ci95`` over trials:

* Table II (the evaluation parameters), the paper's next to each folder's;
* Tables III-VI (metrics per network) and VII (by route, combined network, 40 aircraft;
  the paper's shortest distance beside our gate-centre distance ``centerline_km``, with our
  shortest path through the gates ``shortest_km`` next to it, as ``layered-atm report``
  has them): the paper's setting (homogeneous, no filter), under the paper's numbers and
  captions;
* tables of ours (``Table A1 (ours)``, ...): the same with the CBF-QP filter,
  heterogeneous traffic (the paper gives no table; its homogeneous numbers are repeated
  for reference), the single corridor.

It says how to regenerate it: the ``reproduce`` command of each folder (read back from
its summaries) and this command; and which folders were written before speed and I% were
taken over the corridor traversal (:func:`experiments.report.whole_flight_summary`).
Inputs are checked as ``layered-atm report`` checks them (a bad ``summary.json`` is
skipped with a warning while others are good); errors are one line on stderr, exit
code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments import report, report_figures
from experiments.eval_config import EvalConfig
from experiments.evaluate import filter_gamma_of, filter_label
from experiments.reproduce import SCENARIOS
from experiments.trials import BARRIER_WRITTEN_BEFORE, atomic_write_text, paper_trials
from layered_atm.network import load_network
from layered_atm.validation import ConfigError
from safety.cbf_filter import default_barrier

DEFAULT_OUT = Path("docs/reproduction.md")
SETTING_KEYS = ("controller", "policy", "dynamics", "spawn", "traffic", "route_assignment", "seed")
# the traffic randomness reproduce runs (it has no flag for it: eval's default)
REPRODUCE_TRAFFIC = next(
    f.default for f in dataclasses.fields(EvalConfig) if f.name == "traffic_mode"
)
PAPER_AGENTS = (10, 20, 30, 40)
PAPER_HETEROGENEOUS = 0.3  # reproduce's default --heterogeneous
PAPER_FILTERS = ("none", "cbf")  # reproduce's default --filters
# Paper Table II: parameter -> value as printed
PAPER_EVAL_PARAMS = {
    "Episode length": "200–500 s depending on network size and number of aircraft",
    "Number of aircraft": "10, 20, 30, and 40",
    "Length of air corridor": "1.2 km to 4 km",
    "Number of experiment trials": "50 (for 10-30 agents), 10 (for 40 agents)",
    "Heterogeneous performance case": "A subset of agents is randomly selected and limited "
    "to a reduced maximum speed of 140 knots, while "
    "remaining agents retain v_max = 175 knots",
}
COLS = ("#", "source", "filter", "trials", *(label for _, label, _ in report.MAIN))


@dataclass(frozen=True)
class Source:
    """One ``reproduce`` folder: its runs by ``(network, heterogeneous?, filter)``."""

    folder: Path
    label: str
    setting: dict[str, Any]
    runs: dict[tuple[str, bool, str], dict[str, Any]]
    timing: dict[str, Any] | None

    def run(self, net: str, het: bool, filt: str) -> dict[str, Any] | None:
        return self.runs.get((net, het, filt))

    def filters(self, net: str, het: bool) -> list[str]:
        return [f for f in report_figures.FILTER_ORDER if (net, het, f) in self.runs]


def _is_het(s: dict[str, Any]) -> bool:
    return any((s.get("num_slow") or {}).values())


def load_source(folder: Path) -> tuple[dict[str, Any], dict[tuple[str, bool, str], Any]]:
    """``(setting, runs)`` of the reproduce folder ``folder``; ConfigError when it holds
    no valid summary, more than one setting (:data:`SETTING_KEYS`) or a run twice."""
    items = report.find_summaries(folder)
    settings = {
        tuple((k, report.traffic_mode(s) if k == "traffic" else s.get(k)) for k in SETTING_KEYS)
        for _, s in items
    }
    if len(settings) > 1:
        diff = [k for k in SETTING_KEYS if len({dict(st)[k] for st in settings}) > 1]
        raise ConfigError(
            f"{folder}: runs of several settings ({', '.join(diff)} differ); "
            "give one reproduce folder per setting"
        )
    runs: dict[tuple[str, bool, str], dict[str, Any]] = {}
    for path, s in items:
        key = (report.scenario_name(s), _is_het(s), filter_label(s, gamma=False))
        if key in runs:
            raise ConfigError(
                f"{folder}: two runs of {key[0]}, "
                f"{'heterogeneous' if key[1] else 'homogeneous'}, filter "
                f"{key[2]} (one is {path})"
            )
        runs[key] = s
    return dict(next(iter(settings))), runs


def load_sources(folders: Sequence[Path]) -> list[Source]:
    """The folders as sources, labelled by the settings that tell them apart."""
    loaded = [(Path(f), *load_source(Path(f))) for f in folders]
    labels = []
    for _, setting, _ in loaded:
        label = f"{setting['dynamics']} dynamics, {setting['spawn']} spawn"
        if len({st["traffic"] for _, st, _ in loaded}) > 1:
            label += f", {setting['traffic']} traffic"
        if len({st["controller"] for _, st, _ in loaded}) > 1:
            label = f"{setting['controller']}, {label}"
        labels.append(label)
    for k, (folder, _, _) in enumerate(loaded):
        if labels.count(labels[k]) > 1:
            labels[k] += f" ({folder})"
    return [
        Source(folder, label, setting, runs, report_figures.read_timing(folder))
        for (folder, setting, runs), label in zip(loaded, labels)
    ]


# ---------------------------------------------------------------------------- commands
def reproduce_command(src: Source) -> str:
    """The ``layered-atm reproduce`` command that makes ``src``'s folder (its settings as
    its summaries record them)."""
    st = src.setting
    summaries = list(src.runs.values())
    args = ["layered-atm", "reproduce", "--out", str(src.folder)]
    quick = bool(src.timing and src.timing.get("quick") is True)
    agents = sorted({int(n) for s in summaries for n in s["results"]})
    trials = {int(n): t for s in summaries for n, t in (s.get("trials_by_agents") or {}).items()}
    if quick:
        args.append("--quick")
    default_agents = [10, 20] if quick else list(PAPER_AGENTS)
    if agents != default_agents:
        args += ["--agents", *map(str, agents)]
    default_trials = {n: (2 if quick else paper_trials(n)) for n in agents}
    if trials != default_trials and len(set(trials.values())) == 1:
        args += ["--trials", str(next(iter(trials.values())))]
    nets = [n for n in SCENARIOS if any(k[0] == n for k in src.runs)]
    if nets != list(SCENARIOS):
        args += ["--scenarios", *nets]
    filters = [f for f in report_figures.FILTER_ORDER if any(k[2] == f for k in src.runs)]
    if sorted(filters) != sorted(PAPER_FILTERS):
        args += ["--filters", *filters]
    traffic = [
        t for t, het in (("hom", False), ("het", True)) if any(k[1] == het for k in src.runs)
    ]
    if traffic != ["hom", "het"]:
        args += ["--traffic", *traffic]
    het = {s.get("heterogeneous") for s in summaries if _is_het(s)}
    if het and het != {PAPER_HETEROGENEOUS}:
        args += ["--heterogeneous", f"{next(iter(het)):g}"]
    args += ["--controller", st["controller"]]
    if st["policy"]:
        args += ["--policy", st["policy"]]
    args += ["--dynamics", st["dynamics"], "--spawn", st["spawn"]]
    gammas = {filter_gamma_of(s) for s in summaries} - {None}
    if gammas:
        args += ["--filter-gamma", f"{min(gammas):g}"]
    barriers = {
        s.get("filter_barrier", BARRIER_WRITTEN_BEFORE) for s in summaries if s["filter"] == "cbf"
    } - {default_barrier(st["dynamics"])}
    if barriers:
        args += ["--filter-barrier", min(barriers)]
    if st["seed"]:
        args += ["--seed", str(st["seed"])]
    return shlex.join(args)


def doc_command(folders: Sequence[Path], out: Path) -> str:
    """This module's command that writes ``out`` from ``folders``."""
    return shlex.join(
        ["python", "-m", "experiments.reproduction_doc", *map(str, folders), "--out", str(out)]
    )


# ---------------------------------------------------------------------------- tables
def _paper_row(n: int, ref: tuple, note: str = "") -> list[str]:
    return [str(n), "paper" + note, "none", str(paper_trials(n)), *(f"{v:g}" for v in ref)]


def identical_trials(s: dict[str, Any], n: int) -> bool:
    """Whether every trial at ``n`` aircraft in summary ``s`` gave the same paper metrics
    (more than one trial, each metric's standard deviation 0): a setting without
    randomness between trials."""
    stats = [report.result_stat(s, n, k) for k, _, _ in report.MAIN]
    return all(
        isinstance(st, dict) and (st.get("n") or 0) > 1 and st.get("std") == 0 for st in stats
    )


def _run_row(n: int, src: Source, filt: str, s: dict[str, Any]) -> list[str]:
    trials = (s.get("trials_by_agents") or {}).get(str(n))
    mark = " ‡" if identical_trials(s, n) else ""
    return [
        str(n),
        src.label,
        filt,
        "--" if trials is None else f"{trials}{mark}",
        *(report.fmt_stat(report.result_stat(s, n, k), d) for k, _, d in report.MAIN),
    ]


def metric_rows(
    sources: Sequence[Source],
    net: str,
    het: bool,
    filters: Sequence[str],
    paper: dict[int, tuple] | None,
    paper_note: str = "",
) -> list[list[str]]:
    """Per aircraft count: the paper's row (when ``paper`` has the count), then each
    source's run of each of ``filters``."""
    counts = sorted(
        {
            int(n)
            for src in sources
            for f in filters
            if (s := src.run(net, het, f))
            for n in s["results"]
        }
    )
    rows = []
    for n in counts:
        if paper is not None and n in paper:
            rows.append(_paper_row(n, paper[n], paper_note))
        for src in sources:
            for f in filters:
                s = src.run(net, het, f)
                if s is not None and str(n) in s["results"]:
                    rows.append(_run_row(n, src, f, s))
    return rows


ROUTE_HEAD = (
    "Route",
    "source",
    "filter",
    "aircraft (all trials)",
    "through gates",
    *(label for _, label, _ in report.ROUTE_COLS),
)


def route_rows(
    sources: Sequence[Source], n: int, filters: Sequence[str], paper_note: str | None
) -> list[list[str]]:
    """Per route at ``n`` aircraft (combined, homogeneous): the paper's row (when
    ``paper_note`` is not None; its numbers are at 40 aircraft, its shortest distance the
    gate-centre one), then each source's (columns as in :func:`report.route_rows`)."""
    names: list[str] = list(report.PAPER_ROUTES) if paper_note is not None else []
    for src in sources:
        for f in filters:
            s = src.run("combined", False, f)
            for r in ((s or {}).get("routes") or {}).get(str(n), {}):
                if r not in names:
                    names.append(r)
    rows = []
    for r in names:
        if paper_note is not None and r in report.PAPER_ROUTES:
            rows.append(
                [
                    r,
                    "paper" + paper_note,
                    "none",
                    "--",
                    "--",
                    *(report.paper_route(r, k) for k, _, _ in report.ROUTE_COLS),
                ]
            )
        for src in sources:
            for f in filters:
                s = src.run("combined", False, f)
                if s is None or r not in (s.get("routes") or {}).get(str(n), {}):
                    continue
                rows.append(
                    [
                        r,
                        src.label,
                        f,
                        *(
                            report.fmt_count(report.route_stat(s, n, r, k))
                            for k in ("aircraft", "through_gates")
                        ),
                        *(
                            report.fmt_stat(report.route_stat(s, n, r, k), d)
                            for k, _, d in report.ROUTE_COLS
                        ),
                    ]
                )
    return rows


def _table(label: str, caption: str, head: Sequence[str], rows: list[list[str]]) -> str:
    return report.md_captioned(report.Table(label, caption, list(head), rows))


def _range(values: Sequence[float], unit: str) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:g} {unit}" if lo == hi else f"{lo:g}–{hi:g} {unit}"


def eval_params(sources: Sequence[Source]) -> str:
    """Table II: the paper's evaluation parameters next to each source's."""
    rows = []
    cols: list[list[str]] = []
    for src in sources:
        ss = list(src.runs.values())
        episode = [float(v) for s in ss for v in (s.get("episode_s") or {}).values()]
        agents = sorted({int(n) for s in ss for n in s["results"]})
        trials = {int(n): t for s in ss for n, t in (s.get("trials_by_agents") or {}).items()}
        lengths = []
        for net in sorted({k[0] for k in src.runs}):
            try:
                network = load_network(net)
            except ConfigError:
                continue
            if not network.randomized:
                lengths += [c.length_km for c in network.corridors]
        slow: dict[str, int] = {}
        for s in ss:
            if _is_het(s):
                slow.update(s.get("num_slow") or {})
        cols.append(
            [
                _range(episode, "s") if episode else "--",
                ", ".join(map(str, agents)),
                _range([round(x, 2) for x in lengths], "km") + " (networks other than single)"
                if lengths
                else "--",
                ", ".join(f"{t} ({n})" for n, t in sorted(trials.items())),
                (
                    "; ".join(
                        f"{v} of {k}" for k, v in sorted(slow.items(), key=lambda kv: int(kv[0]))
                    )
                    + " aircraft limited to 140 kt, the others 175 kt"
                )
                if slow
                else "none run",
            ]
        )
    for k, (param, value) in enumerate(PAPER_EVAL_PARAMS.items()):
        rows.append([param, value, *(c[k] for c in cols)])
    head = ["Parameter", "paper", *(src.label for src in sources)]
    return _table(
        "Table II",
        'Parameters used for evaluation. Ours: trials given as "trials (aircraft)".',
        head,
        rows,
    )


def _het_caption(sources: Sequence[Source], net: str) -> str:
    slow: dict[str, int] = {}
    for src in sources:
        for f in src.filters(net, True):
            slow.update(src.run(net, True, f).get("num_slow") or {})
    return "; ".join(f"{v} of {k}" for k, v in sorted(slow.items(), key=lambda kv: int(kv[0])))


def network_tables(sources: Sequence[Source], net: str, ours: Iterator[str]) -> list[str]:
    """The tables of network ``net``: the paper's setting, with the filter, heterogeneous."""
    parts = []
    paper = report.PAPER_TABLES.get(net)
    filters = [
        f for f in report_figures.FILTER_ORDER if any(f in s.filters(net, False) for s in sources)
    ]
    others = [f for f in filters if f != "none"]
    if paper is not None and "none" in filters:
        parts.append(
            _table(
                f"Table {report.PAPER_TABLE_NO[net]}",
                report.PAPER_CAPTIONS[net] + " Ours: homogeneous traffic, no filter.",
                COLS,
                metric_rows(sources, net, False, ["none"], paper),
            )
        )
    fs = filters if paper is None else others
    if fs:
        what = (
            "single corridor (the paper's prior work; no table in the paper)"
            if net == "single"
            else net
        )
        parts.append(
            _table(
                next(ours),
                f"{what}, homogeneous traffic, filter "
                f"{' and '.join(fs)}"
                + ("; the paper's numbers (no filter) for reference" if paper else "")
                + ".",
                COLS,
                metric_rows(sources, net, False, fs, paper, " (no filter)"),
            )
        )
    het = [
        f for f in report_figures.FILTER_ORDER if any(f in s.filters(net, True) for s in sources)
    ]
    if het:
        parts.append(
            _table(
                next(ours),
                f"{net}, heterogeneous traffic "
                f"({_het_caption(sources, net)} aircraft at 140 kt), filter "
                + " and ".join(het)
                + (
                    "; the paper has no such table: its homogeneous numbers for reference"
                    if paper
                    else ""
                )
                + ".",
                COLS,
                metric_rows(sources, net, True, het, paper, " (homogeneous)"),
            )
        )
    if net == report.PAPER_ROUTE_TABLE[1]:
        parts += _route_tables(sources, filters, ours)
    return parts


def _route_tables(
    sources: Sequence[Source], filters: Sequence[str], ours: Iterator[str]
) -> list[str]:
    """Table VII (40 aircraft, no filter) and ours (the filter; or the largest aircraft
    count run when no source ran 40)."""
    no, net, n_paper = report.PAPER_ROUTE_TABLE
    counts = {
        int(n)
        for src in sources
        for f in filters
        for n in ((src.run(net, False, f) or {}).get("routes") or {})
    }
    if not counts:
        return []
    if n_paper not in counts:
        n = max(counts)
        return [
            _table(
                next(ours),
                f"{net}, homogeneous traffic: statistics by route, {n} "
                f"aircraft, filter {' and '.join(filters)}; the paper's Table {no} "
                f"({n_paper} aircraft, no filter) for reference. {report.ROUTE_LEGEND}",
                ROUTE_HEAD,
                route_rows(sources, n, filters, f" ({n_paper} aircraft)"),
            )
        ]
    parts = []
    if "none" in filters:
        parts.append(
            _table(
                f"Table {no}",
                f"{report.PAPER_ROUTE_CAPTION} Ours: no filter. {report.ROUTE_LEGEND}",
                ROUTE_HEAD,
                route_rows(sources, n_paper, ["none"], ""),
            )
        )
    others = [f for f in filters if f != "none"]
    if others:
        parts.append(
            _table(
                next(ours),
                f"{net}, homogeneous traffic: statistics by route, "
                f"{n_paper} aircraft, filter {' and '.join(others)}; the paper's "
                f"numbers (no filter) for reference. {report.ROUTE_LEGEND}",
                ROUTE_HEAD,
                route_rows(sources, n_paper, others, " (no filter)"),
            )
        )
    return parts


# ---------------------------------------------------------------------------- document
def render(sources: Sequence[Source], out: Path) -> str:
    """The whole document (Markdown)."""
    folders = [src.folder for src in sources]
    quick = [src for src in sources if src.timing and src.timing.get("quick") is True]
    parts = [
        "# The paper's tables, reproduced\n",
        "Generated by `experiments/reproduction_doc.py` from the `layered-atm reproduce` "
        "folders below; do not edit by hand.\n",
    ]
    if quick:
        parts.append(
            "> **Built from `--quick` runs** ("
            + ", ".join(f"`{src.folder}`" for src in quick)
            + "): a check of the pipeline with few "
            "trials and aircraft counts, not a reproduction of the paper's numbers. The "
            "full runs: the same commands without `--quick`.\n"
        )
    parts.append(
        "## How to regenerate\n\n```sh\n"
        + "\n".join([reproduce_command(src) for src in sources] + [doc_command(folders, out)])
        + "\n```\n\nThe `reproduce` commands are read back from each folder's summaries "
        "(add `--workers K` to choose the number of processes; an interrupted `reproduce` "
        "resumes when run again).\n"
    )
    other = [src for src in sources if src.setting["traffic"] != REPRODUCE_TRAFFIC]
    if other:
        parts.append(
            "> **Not reproducible as written:** "
            + ", ".join(f"`{src.folder}` has {src.setting['traffic']} traffic" for src in other)
            + f"; `reproduce` now runs {REPRODUCE_TRAFFIC} traffic.\n"
        )
    before = [src for src in sources if any(map(report.whole_flight_summary, src.runs.values()))]
    if before:
        parts.append(
            "> **Older metrics:** "
            + ", ".join(f"`{src.folder}`" for src in before)
            + f" {'was' if len(before) == 1 else 'were'} {report.WHOLE_FLIGHT_NOTE} "
            "Run them again into new folders to fill them in (run again in place, "
            "reproduce resumes their old trials).\n"
        )
    rows = []
    for src in sources:
        st = src.setting
        rows.append(
            [
                f"`{src.folder}`",
                src.label,
                st["controller"],
                str(st["policy"] or "--"),
                st["dynamics"],
                st["spawn"],
                st["traffic"],
                str(st["route_assignment"]),
                str(st["seed"]),
            ]
        )
    parts.append(
        "## Sources\n\n"
        + report_figures.md_table(
            [
                "folder",
                "source (as in the tables)",
                "controller",
                "policy",
                "dynamics",
                "spawn",
                "traffic",
                "route assignment",
                "seed",
            ],
            rows,
        )
        + "\n"
    )
    parts.append(
        "## Reading the tables\n\n"
        "One row per aircraft count (#) and source. `paper`: the paper's number "
        "(learned policy, no filter, homogeneous traffic); every other row is ours: "
        "mean ± the half-width of its 95% confidence interval over the trials "
        "(Student t; no ± for a single trial); n/a: a metric the folder's summaries "
        "do not have. Speed and I% are over the corridor traversal (first entry "
        "gate to goal), as the paper defines them. `trials`: trials behind the row "
        "(the paper's: 50 for 10-30 aircraft, 10 for 40); ‡: every trial gave the "
        "same numbers (nothing in the setting differs between trials), so the ± 0 "
        "is not a measured precision. Filters: `none` (the "
        "paper's setting), `cbf` (the CBF-QP safety filter), `cbf+walls` (with its "
        "corridor-wall barrier). " + report.TABLE_LABELS + " The paper's Table I "
        "(training parameters) is about training and has no counterpart here.\n"
    )
    parts.append(eval_params(sources))
    ours = report.ours_labels()
    for net in sorted({k[0] for src in sources for k in src.runs}, key=report_figures.network_rank):
        parts.append(f"## {net}\n")
        parts += network_tables(sources, net, ours)
    return "\n".join(parts) + "\n"


def write_doc(folders: Sequence[Path], out: Path = DEFAULT_OUT) -> Path:
    """Write the document of the reproduce ``folders`` to ``out``; inputs and the output
    location are checked before anything is written."""
    out = Path(out)
    if out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a folder; give the document's file")
    if len(set(map(Path, folders))) != len(folders):
        raise ConfigError("the same reproduce folder is given twice")
    report.check_out_folder(out.parent, f"--out {str(out)!r}")
    text = render(load_sources(folders), out)
    atomic_write_text(out, text)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.reproduction_doc", description=__doc__.split("\n\n")[0]
    )
    p.add_argument(
        "runs",
        nargs="+",
        metavar="RUN",
        type=Path,
        help="reproduce output folders (e.g. one --dynamics paper, one "
        "--dynamics authors_code --spawn queue)",
    )
    p.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"the document (default {DEFAULT_OUT})"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        print(f"wrote {write_doc(args.runs, args.out)}")
    except ConfigError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    except OSError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc.strerror or exc}: {exc.filename!r}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
