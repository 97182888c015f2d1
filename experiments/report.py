"""``layered-atm report DIR``: tables like the paper's (Markdown and LaTeX) from eval folders.

``DIR`` is one ``eval`` output folder or any folder above several (``reproduce`` writes one
per scenario, traffic mix and filter). Runs that differ only in ``--filter`` are put side
by side. Per group of runs:

* the paper metrics per aircraft count. Where the paper has the table (homogeneous
  traffic on a built-in network), the run without filter is shown next to the paper's
  numbers under the paper's number and caption (Tables III-VI); every other setting
  (the filter, heterogeneous traffic, the single corridor) is in a table of ours,
  numbered ``A1``, ``A2``, ... and labelled "(ours)". Speed and I% are over the corridor
  traversal (first entry gate to goal, :mod:`layered_atm.metrics`);
* the extras (exact I%, speed and I% over the whole flight, minimum separation, NMAC
  count, filter activity, travel time against free-flow time, peak throughput against
  its bound and the 175 kt free-flow reference), ours;
* per route for the largest aircraft count: the shortest distance as the paper gives it
  (the gate-centre polyline, ``centerline_km``) and ours (the shortest path through the
  gates, ``shortest_km``: a lower bound on the distance of an aircraft that passes every
  gate; ``through_gates`` of the finished aircraft did), the actual distance and the
  average speed (the paper's Table VII for the combined network at 40 aircraft without
  filter).

Values are ``mean ± ci95`` over trials (the half-width of the mean's 95% confidence
interval, :func:`experiments.evaluate.trial_stats`); a metric a summary does not have is
``n/a``. A summary written before the traversal metrics (:func:`whole_flight_summary`)
is read in today's names: its speed and I% are the whole-flight extras, its route
``shortest_km`` the gate-centre polyline. A ``summary.json`` that is not a valid summary
is skipped with a warning naming it, as long as another one is valid.

The Markdown report also has, when ``DIR`` holds them (``reproduce`` writes both):

* ``DIR/figures.json`` (:func:`experiments.plots.write_figure_index`): a Figures section,
  the paper's Figs. 7 and 8 (combined network, homogeneous and heterogeneous) from the
  figures listed, then an index of every figure per network;
* ``DIR/timing.json`` (of ``reproduce`` or ``eval``): a Timing section;
* ``capacity.json`` files at or below ``DIR`` (``layered-atm capacity``): a Capacity
  curves section, each curve's table, saturation point and figure (a folder of
  capacity curves alone is a report too).

Either file, when it cannot be read, is skipped with a warning and its section left out.
So ``layered-atm report DIR`` on a ``reproduce`` folder rewrites the whole of its report.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from experiments.capacity import capacity_md, read_curves
from experiments.eval_config import off_nominal_label
from experiments.evaluate import (
    filter_label,
    flow_label,
    is_stat,
    spawn_lookahead_of,
    validate_summary,
)
from experiments.report_figures import (
    figures_md,
    filter_rank,
    md_table,
    network_rank,
    read_figure_index,
    read_timing,
    timing_md,
)
from experiments.trials import atomic_write_text
from layered_atm.config import SPAWN_LOOKAHEAD_S
from layered_atm.validation import ConfigError

# Paper Tables III-VI: (C%, S%, avg speed kt, I%) per aircraft count (homogeneous, no filter).
PAPER_TABLES: dict[str, dict[int, tuple[float, float, float, float]]] = {
    "merge": {
        10: (99, 99, 173.4, 1.25),
        20: (99, 99, 173.3, 1.64),
        30: (99, 99, 173.1, 1.83),
        40: (99, 90, 174.5, 1.48),
    },
    "double_merge": {
        10: (99, 96, 171.9, 4.76),
        20: (99, 92, 172.2, 4.63),
        30: (98, 89, 172.3, 5.16),
        40: (98, 88, 168.2, 5.78),
    },
    "split_merge": {
        10: (99, 99, 173.7, 0.61),
        20: (99, 98, 171.2, 0.57),
        30: (99, 98, 173.9, 0.52),
        40: (99, 98, 174.6, 0.97),
    },
    "combined": {
        10: (98, 99, 171.4, 3.7),
        20: (98, 99, 171.9, 4.2),
        30: (97, 98, 172.8, 3.6),
        40: (96, 97, 173.2, 3.3),
    },
}
# Paper Table VII (combined, 40 aircraft): route -> its numbers, which are our
# PAPER_ROUTE_KEYS (its "Avg. shortest distance" is the gate-centre polyline).
PAPER_ROUTES: dict[str, tuple[float, float, float]] = {
    "R1": (13.8, 14.6, 174.2),
    "R2": (13.8, 14.4, 170.0),
    "R3": (10.3, 11.3, 163.0),
    "R4": (10.3, 11.1, 167.0),
    "R5": (10.7, 11.8, 155.3),
    "R6": (10.7, 11.7, 162.4),
    "R7": (10.7, 11.6, 163.5),
    "R8": (10.7, 11.8, 169.2),
}
PAPER_ROUTE_KEYS = ("centerline_km", "actual_km", "speed_kt")
# The paper's tables: I training and II evaluation parameters, III-VI the metrics per
# network, VII the combined network by route; numbers and captions as printed.
PAPER_TABLE_NO = {"merge": "III", "double_merge": "IV", "split_merge": "V", "combined": "VI"}
PAPER_CAPTIONS = {
    "merge": "Performance metrics for the single-merge corridor scenario.",
    "double_merge": "Performance metrics for the double-merge corridor scenario.",
    "split_merge": "Performance metrics for the split-and-merge corridor scenario.",
    "combined": "Performance metrics for the combined corridor network scenario.",
}
PAPER_ROUTE_TABLE = ("VII", "combined", 40)  # number, network, aircraft count
PAPER_ROUTE_CAPTION = "Statistics by route for the combined corridor scenario with 40 agents."
TABLE_LABELS = (
    "Tables III-VII carry the paper's numbers and captions and show the setting "
    'the paper evaluates (no filter, homogeneous); a table labelled "(ours)" '
    "(A1, A2, ...) is not in the paper: the CBF-QP filter, heterogeneous traffic, "
    "the single corridor, the extra metrics."
)
PAPER_LEGEND = (
    "[paper] is the paper's number (learned policy, no filter, homogeneous "
    "traffic). " + TABLE_LABELS
)

MAIN = (
    ("conformance_pct", "C%", 1),
    ("completion_pct", "S%", 1),
    ("avg_speed_kt", "Avg. speed (kt)", 1),
    ("intervention_pct", "I%", 2),
)
EXTRAS = (
    ("intervention_exact_pct", "I% exact", 2),
    ("avg_speed_from_spawn_kt", "speed from spawn (kt)", 1),
    ("intervention_flight_pct", "I% flight", 2),
    ("intervention_exact_flight_pct", "I% exact flight", 2),
    ("min_separation_km", "min sep (km)", 3),
    ("nmac_count", "NMAC", 2),
    ("filter_intervention_pct", "filter mod %", 1),
    ("filter_infeasible_pct", "filter infeasible %", 2),
    ("filter_infeasible_count", "infeasible QPs", 1),
    ("filter_mean_abs_delta_omega_radps", "mean abs dω (rad/s)", 4),
    ("filter_mean_abs_delta_a_mps2", "mean abs da (m/s²)", 3),
    ("travel_time_ratio", "travel / free-flow", 3),
    ("throughput_peak_per_min", "peak exits/min", 1),
    ("throughput_bound_peak_per_min", "bound exits/min", 1),
    ("throughput_reference_peak_per_min", "175 kt ref. exits/min", 1),
    ("throughput_steady_per_min", "steady exits/min", 2),
    ("entry_delay_mean_s", "entry delay mean (s)", 1),
    ("entry_delay_max_s", "entry delay max (s)", 1),
)
EXTRAS_LEGEND = (
    "Avg. speed and I% in the paper's metrics are over the corridor traversal "
    "(first entry gate to goal); speed from spawn and I% flight: the same over "
    "the whole flight; exact: separation checked between steps too; exits/min: "
    "peak of the 60 s window, of its bound (no aircraft exits before its "
    "fastest possible flight from its spawn) and of the 175 kt free-flow "
    "reference (not a bound); steady exits/min: over the middle half of the "
    "exits; entry delay: wait before the entry point (release less demand time)."
)
ROUTE_COLS = (
    ("centerline_km", "shortest, gate centres (km)", 2),
    ("shortest_km", "shortest through gates (km)", 2),
    ("actual_km", "actual (km)", 2),
    ("speed_kt", "speed (kt)", 1),
)
ROUTE_COUNTS = ("aircraft", "finished", "through_gates")  # a route's counts (all trials)
ROUTE_LEGEND = (
    "Shortest, gate centres: the route's polyline through its gate centres, the "
    "paper's shortest distance; shortest through gates: the shortest path through "
    "every gate, a lower bound on the actual distance of the aircraft that pass "
    "every gate (through gates: how many of the finished aircraft did, all "
    "trials); actual distance and speed between the first entry gate and the "
    "last exit gate, finished aircraft."
)
# A summary written before the traversal metrics (whole_flight_summary) holds some of
# today's metrics under another name: today's key -> its key there. Today's metrics of
# those names it does not have.
WHOLE_FLIGHT_KEYS = {
    "avg_speed_from_spawn_kt": "avg_speed_kt",
    "intervention_flight_pct": "intervention_pct",
    "intervention_exact_flight_pct": "intervention_exact_pct",
    "throughput_reference_peak_per_min": "throughput_bound_peak_per_min",
}
WHOLE_FLIGHT_ROUTE_KEYS = {"centerline_km": "shortest_km"}
WHOLE_FLIGHT_NOTE = (
    "written before speed and I% were taken over the corridor traversal: "
    "there the paper's speed and I% and the throughput bound are n/a; its "
    "whole-flight speed and I% are the extras from spawn and flight, its "
    "175 kt curve the reference, its routes' shortest distance the "
    "gate-centre one (its free-flow times followed the gate centres, not the "
    "shortest path)."
)
T = TypeVar("T")


def _is_stat(st: Any) -> bool:
    return is_stat(st) and all(
        v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v))
        for v in st.values()
    )


def _report_key_errors(d: dict[str, Any]) -> list[str]:
    """What is wrong with the optional summary keys the report reads (validate_summary
    checks the contract's own)."""
    errs = [
        f"{k!r} must be a string"
        for k in ("network", "spawn", "route_assignment")
        if d.get(k) is not None and not isinstance(d[k], str)
    ]
    if d.get("num_slow") is not None and not isinstance(d["num_slow"], dict):
        errs.append("'num_slow' must be an object")
    routes = d.get("routes") or {}
    if not (
        isinstance(routes, dict)
        and all(
            isinstance(by_route, dict)
            and all(
                isinstance(r, dict)
                and all(_is_stat(r[k]) for k, _, _ in ROUTE_COLS if k in r)
                and all(_is_count(r.get(k)) for k in ROUTE_COUNTS)
                for r in by_route.values()
            )
            for by_route in routes.values()
        )
    ):
        errs.append("'routes' must map aircraft counts to routes to {'mean', 'std'} statistics")
    return errs


def _is_count(x: Any) -> bool:  # noqa: ANN401 - any JSON value
    """Whether ``x`` is a route's count of aircraft (a non-negative integer) or absent."""
    return x is None or (isinstance(x, int) and not isinstance(x, bool) and x >= 0)


def whole_flight_summary(s: dict[str, Any]) -> bool:
    """Whether summary ``s`` was written before speed and I% were taken over the corridor
    traversal (its results have no ``throughput_reference_peak_per_min``, which every
    later summary has): its ``avg_speed_kt``, ``intervention_pct`` and
    ``intervention_exact_pct`` are then the whole-flight figures, its
    ``throughput_bound_peak_per_min`` the 175 kt reference and its routes' ``shortest_km``
    the gate-centre polyline (:data:`WHOLE_FLIGHT_KEYS`)."""
    return bool(s["results"]) and not any(
        isinstance(r, dict) and "throughput_reference_peak_per_min" in r
        for r in s["results"].values()
    )


def _key_in(s: dict[str, Any], key: str, renamed: dict[str, str]) -> str | None:
    """The key under which summary ``s`` holds today's ``key`` (None when it has none)."""
    if not whole_flight_summary(s):
        return key
    if key in renamed:
        return renamed[key]
    return None if key in renamed.values() else key


def result_stat(s: dict[str, Any], n: int, key: str) -> dict[str, Any] | None:
    """The statistics of metric ``key`` (today's definition) at ``n`` aircraft in summary
    ``s``; None where it has none."""
    k = _key_in(s, key, WHOLE_FLIGHT_KEYS)
    return None if k is None else (s["results"].get(str(n)) or {}).get(k)


def route_stat(s: dict[str, Any], n: int, route: str, key: str) -> Any:  # noqa: ANN401
    """Route ``route``'s ``key`` (today's definition; statistics or a count) at ``n``
    aircraft in summary ``s``; None where it has none."""
    k = _key_in(s, key, WHOLE_FLIGHT_ROUTE_KEYS)
    return (
        None if k is None else (((s.get("routes") or {}).get(str(n)) or {}).get(route) or {}).get(k)
    )


def fmt_count(x: int | None, tex: bool = False) -> str:
    """A count, or ``n/a`` (``--`` in LaTeX) when absent."""
    return ("--" if tex else "n/a") if x is None else str(x)


def paper_route(route: str, key: str) -> str:
    """The paper's Table VII number of ``route`` for ``key`` (``--`` where it has none)."""
    v = PAPER_ROUTES.get(route)
    return (
        "--" if v is None or key not in PAPER_ROUTE_KEYS else f"{v[PAPER_ROUTE_KEYS.index(key)]:g}"
    )


def read_summary(path: Path) -> dict[str, Any]:
    """The summary in ``path``; ConfigError naming the file when it cannot be read, is not
    JSON (e.g. truncated) or is not a valid summary."""
    try:
        d = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(
            f"{path}: cannot be read ({exc.strerror or type(exc).__name__})"
        ) from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    try:
        validate_summary(d)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    errs = _report_key_errors(d)
    if errs:
        raise ConfigError(f"{path}: invalid summary: " + "; ".join(errs))
    return d


def keep_good(good: list[T], problems: Sequence[str], nothing: str) -> list[T]:
    """``good``, after a warning on stderr for each of ``problems`` (inputs skipped); when
    nothing is good, ConfigError on one line: the problem when there is one, else
    ``nothing`` with how many were skipped and the first."""
    if good:
        for msg in problems:
            print(f"warning: skipping {msg}", file=sys.stderr)
        return good
    if len(problems) == 1:
        raise ConfigError(problems[0])
    if problems:
        raise ConfigError(f"{nothing} ({len(problems)} skipped, the first: {problems[0]})")
    raise ConfigError(nothing)


def input_folder(root: Path) -> Path:
    """``root``, when it is an existing folder (ConfigError otherwise)."""
    root = Path(root)
    if not root.exists():
        raise ConfigError(f"{root}: no such folder")
    if not root.is_dir():
        raise ConfigError(f"{root}: not a folder (give an eval output folder or one above several)")
    return root


def check_out_folder(path: Path, what: str) -> None:
    """ConfigError naming ``what`` unless ``path`` is a folder or can be created as one
    (nothing is created): not an existing file, not under one, and writable."""
    path = Path(path)
    existing = path
    while not os.path.lexists(existing) and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{what}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{what}: no permission to write in {existing}")


def find_summaries(root: Path) -> list[tuple[Path, dict[str, Any]]]:
    """``(run folder, summary)`` of ``root`` when it is an eval folder, else of every eval
    folder below it; one whose summary.json is not valid is skipped (see :func:`keep_good`)."""
    root = input_folder(root)
    paths = (
        [root / "summary.json"]
        if (root / "summary.json").is_file()
        else sorted(root.rglob("summary.json"))
    )
    if not paths:
        raise ConfigError(f"{root}: no summary.json found (run layered-atm eval first)")
    good, problems = [], []
    for p in paths:
        try:
            good.append((p.parent, read_summary(p)))
        except ConfigError as exc:
            problems.append(str(exc))
    return keep_good(good, problems, f"{root}: no valid summary.json")


def scenario_name(summary: dict[str, Any]) -> str:
    s = summary.get("network") or summary["scenario"]
    return str(s)


def group_key(s: dict[str, Any]) -> tuple:
    """What runs put side by side share: all but the filter and the aircraft counts (the
    slow aircraft by their rule, ``heterogeneous``, where the summary has it)."""
    slow = (
        s["heterogeneous"]
        if "heterogeneous" in s
        else json.dumps(s.get("num_slow", {}), sort_keys=True)
    )
    return (
        s["scenario"],
        s["controller"],
        s["dynamics"],
        spawn_label(s),
        traffic_mode(s),
        slow,
        s.get("route_assignment"),
        flow_mode(s),
        off_nominal_label(s.get("off_nominal") or {}),
    )


def spawn_label(s: dict[str, Any]) -> str:
    """The summary's spawn mode, with its spawn look-ahead where it is not the default
    (``metered (look-ahead 0 s)``: the distance check alone, as before it was recorded)."""
    look = spawn_lookahead_of(s)
    return f"{s.get('spawn', '?')}" + (
        f" (look-ahead {look:g} s)" if look != SPAWN_LOOKAHEAD_S else ""
    )


def traffic_mode(s: dict[str, Any]) -> str:
    """The summary's per-trial traffic randomness (``deterministic`` before it was
    recorded)."""
    return str(s.get("traffic") or "deterministic")


def flow_mode(s: dict[str, Any]) -> str:
    """The summary's flow layer with the parameters it set (``fixed`` before it was
    recorded; :func:`experiments.evaluate.flow_label`)."""
    return flow_label({**s, "flow": s.get("flow") or "fixed"})


def group_title(s: dict[str, Any], slow: dict[str, int]) -> str:
    """``network - controller, fleet, dynamics, spawn, traffic[, flow]`` of the runs like
    ``s`` whose slow aircraft per count are ``slow`` (the flow layer when not ``fixed``)."""
    het = (
        "homogeneous"
        if not any(slow.values())
        else "heterogeneous ("
        + ", ".join(f"{v} of {k}" for k, v in sorted(slow.items(), key=lambda kv: int(kv[0])))
    )
    het += " at 140 kt)" if any(slow.values()) else ""
    conditions = off_nominal_label(s.get("off_nominal") or {})
    return (
        f"{scenario_name(s)} - {s['controller']} controller, {het}, dynamics "
        f"{s['dynamics']}, spawn {spawn_label(s)}, {traffic_mode(s)} traffic"
        + ("" if flow_mode(s) == "fixed" else f", {flow_mode(s)} flow")
        + (f"; off-nominal: {conditions}" if conditions else "")
    )


def group_runs(items: Sequence[tuple[Path, dict[str, Any]]]) -> list[dict[str, Any]]:
    """The runs grouped by :func:`group_key`: ``{"title", "runs": {filter: summary},
    "paths": {filter: folder}, "first", "filters"}``, in :data:`SCENARIO_ORDER`."""
    groups: dict[tuple, dict[str, Any]] = {}
    for path, s in items:
        g = groups.setdefault(group_key(s), {"runs": {}, "paths": {}, "first": s})
        g["runs"][filter_label(s)] = s
        g["paths"][filter_label(s)] = path
    for g in groups.values():
        g["filters"] = sorted(g["runs"], key=filter_rank)
        slow: dict[str, int] = {}
        for s in g["runs"].values():
            slow.update(s.get("num_slow") or {})
        g["title"] = group_title(g["first"], slow)

    def order(g: dict[str, Any]) -> tuple:
        s = g["first"]
        return (network_rank(scenario_name(s)), any((s.get("num_slow") or {}).values()), g["title"])

    return sorted(groups.values(), key=order)


def fmt_stat(st: dict[str, Any] | None, digits: int, tex: bool = False) -> str:
    """``mean ± ci95`` (the 95% confidence interval's half-width); ``mean ± std†`` for a
    summary of version 1, which has no interval; the mean alone for a single trial."""
    if not st or st.get("mean") is None:
        return "--" if tex else "n/a"
    pm = r" $\pm$ " if tex else " ± "
    if "ci95" in st:
        half = st["ci95"]
        return f"{st['mean']:.{digits}f}" + ("" if half is None else f"{pm}{half:.{digits}f}")
    if st.get("std") is None:
        return f"{st['mean']:.{digits}f}"
    return f"{st['mean']:.{digits}f}{pm}{st['std']:.{digits}f}†"


def _paper_ref(group: dict[str, Any]) -> dict[int, tuple] | None:
    """The paper's Table III-VI numbers for a homogeneous group on a built-in network
    under the paper's fixed metering."""
    s = group["first"]
    slow = s.get("num_slow") or {}
    if any(slow.values()) or flow_mode(s) != "fixed":
        return None
    return PAPER_TABLES.get(scenario_name(s))


def _counts(group: dict[str, Any]) -> list[int]:
    ns: set[int] = set()
    for s in group["runs"].values():
        ns.update(int(n) for n in s["results"])
    return sorted(ns)


def table_rows(
    group: dict[str, Any],
    cols: Sequence[tuple[str, str, int]],
    filters: Sequence[str],
    paper: bool,
    tex: bool = False,
) -> tuple[list[str], list[list[str]]]:
    """One row per aircraft count: each of ``cols`` for each of ``filters`` (and the
    paper's number after them when ``paper`` and the group has one)."""
    ref = _paper_ref(group) if paper else None
    head = ["#"]
    for _, label, _ in cols:
        for f in filters:
            head.append(f"{label} [{f}]")
        if ref:
            head.append(f"{label} [paper]")
    rows = []
    for n in _counts(group):
        row = [str(n)]
        for i, (key, _, d) in enumerate(cols):
            for f in filters:
                row.append(fmt_stat(result_stat(group["runs"][f], n, key), d, tex))
            if ref:
                v = ref.get(n)
                row.append("--" if v is None else f"{v[i]:g}")
        rows.append(row)
    return head, rows


def long_rows(
    group: dict[str, Any], cols: Sequence[tuple[str, str, int]], tex: bool = False
) -> tuple[list[str], list[list[str]]]:
    """One row per (aircraft count, filter): for tables with many columns."""
    head = ["#", "filter"] + [label for _, label, _ in cols]
    rows = []
    for n in _counts(group):
        for f in group["filters"]:
            s = group["runs"][f]
            rows.append([str(n), f] + [fmt_stat(result_stat(s, n, k), d, tex) for k, _, d in cols])
    return head, rows


def route_counts(group: dict[str, Any]) -> list[int]:
    """The aircraft counts with route statistics in some run of the group."""
    return [
        n
        for n in _counts(group)
        if any(str(n) in (s.get("routes") or {}) for s in group["runs"].values())
    ]


def route_rows(
    group: dict[str, Any], n: int, filters: Sequence[str], paper: bool, tex: bool = False
) -> tuple[list[str], list[list[str]]]:
    """Per route at ``n`` aircraft: the aircraft on it and, for each of ``filters``, how
    many of them finished through every gate, then each of :data:`ROUTE_COLS` for each of
    ``filters`` (and the paper's number after them, when ``paper`` and it has one)."""
    head = ["Route", "aircraft (all trials)"] + [f"through gates [{f}]" for f in filters]
    for key, label, _ in ROUTE_COLS:
        head += [f"{label} [{f}]" for f in filters]
        if paper and key in PAPER_ROUTE_KEYS:
            head.append(f"{label} [paper]")
    runs = [group["runs"][f] for f in filters]
    names: list[str] = []
    for s in runs:
        for r in (s.get("routes") or {}).get(str(n), {}):
            if r not in names:
                names.append(r)
    rows = []
    for r in names:
        aircraft = next(
            (a for s in runs if (a := route_stat(s, n, r, "aircraft")) is not None), None
        )
        row = [r, fmt_count(aircraft, tex)]
        row += [fmt_count(route_stat(s, n, r, "through_gates"), tex) for s in runs]
        for key, _, d in ROUTE_COLS:
            row += [fmt_stat(route_stat(s, n, r, key), d, tex) for s in runs]
            if paper and key in PAPER_ROUTE_KEYS:
                row.append(paper_route(r, key))
        rows.append(row)
    return head, rows


@dataclass(frozen=True)
class Table:
    """A table of the report: ``label`` ("Table III", "Table A2 (ours)"), its caption
    and cells."""

    label: str
    caption: str
    head: list[str]
    rows: list[list[str]]

    @property
    def number(self) -> str:
        """``III``, ``A2``: what LaTeX prints as the table's number."""
        return self.label.split()[1]


def ours_labels() -> Iterator[str]:
    """``Table A1 (ours)``, ``Table A2 (ours)``, ...: the labels of tables not in the paper."""
    return (f"Table A{k} (ours)" for k in itertools.count(1))


def group_tables(g: dict[str, Any], ours: Iterator[str], tex: bool = False) -> list[Table]:
    """The tables of one group of runs (module docstring), ours labelled from ``ours``."""
    title, filters = g["title"], g["filters"]
    net = scenario_name(g["first"])
    ref = _paper_ref(g)
    paper_main = bool(ref) and "none" in filters
    tables = []
    if paper_main:
        head, rows = table_rows(g, MAIN, ["none"], paper=True, tex=tex)
        tables.append(
            Table(
                f"Table {PAPER_TABLE_NO[net]}",
                f"{PAPER_CAPTIONS[net]} Ours: {title}, no filter; [paper]: the paper's numbers.",
                head,
                rows,
            )
        )
    if not (paper_main and filters == ["none"]):
        what = "without and with the filter" if len(filters) > 1 else f"filter {filters[0]}"
        head, rows = table_rows(g, MAIN, filters, paper=True, tex=tex)
        tables.append(
            Table(
                next(ours),
                f"{title}: the paper's metrics, {what}"
                + ("; [paper]: the paper's numbers (no filter), for reference" if ref else "")
                + ".",
                head,
                rows,
            )
        )
    head, rows = long_rows(g, EXTRAS, tex=tex)
    tables.append(Table(next(ours), f"{title}: extra metrics. {EXTRAS_LEGEND}", head, rows))
    counts = route_counts(g)
    if not counts:
        return tables
    no, route_net, route_n = PAPER_ROUTE_TABLE
    paper_routes = bool(ref) and net == route_net and "none" in filters and route_n in counts
    if paper_routes:
        head, rows = route_rows(g, route_n, ["none"], True, tex)
        tables.append(
            Table(
                f"Table {no}",
                f"{PAPER_ROUTE_CAPTION} Ours: {title}, no filter; "
                f"[paper]: the paper's numbers. {ROUTE_LEGEND}",
                head,
                rows,
            )
        )
    n = max(counts)
    if not (paper_routes and n == route_n and filters == ["none"]):
        head, rows = route_rows(g, n, filters, False, tex)
        tables.append(
            Table(
                next(ours),
                f"{title}: statistics by route, {n} aircraft. {ROUTE_LEGEND}",
                head,
                rows,
            )
        )
    return tables


def md_captioned(t: Table) -> str:
    """A table with its label and caption above it, in Markdown."""
    return f"**{t.label}:** {t.caption}\n\n{md_table(t.head, t.rows)}\n"


def _tex_escape(s: str) -> str:
    return (
        s.replace("%", r"\%")
        .replace("#", r"\#")
        .replace("_", r"\_")
        .replace("±", r"$\pm$")
        .replace("ω", r"$\omega$")
        .replace("²", "$^2$")
    )


def tex_table(t: Table) -> str:
    """``t`` as a LaTeX table numbered as its label says (``\thetable`` set inside it)."""
    caption = ("(ours) " if t.label.endswith("(ours)") else "") + t.caption
    spec = "|c||" + "c|" * (len(t.head) - 1)
    lines = [
        r"\begin{table}[ht!]",
        r"\centering",
        r"\renewcommand{\thetable}{" + t.number + "}",
        r"\caption{" + _tex_escape(caption) + "}",
        r"\resizebox{\linewidth}{!}{%",
        r"\begin{tabular}{" + spec + "}",
        r"\hline",
        " & ".join(_tex_escape(h) for h in t.head) + r" \\",
        r"\hline \hline",
    ]
    lines += [" & ".join(_tex_escape(c) for c in r) + r" \\" for r in t.rows]
    lines += [r"\hline", r"\end{tabular}}", r"\end{table}"]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- extras
# ---------------------------------------------------------------------------- render
def render(
    groups: Sequence[dict[str, Any]],
    fmt: str,
    figures: Sequence[dict[str, Any]] | None = None,
    timing: dict[str, Any] | None = None,
    link: Callable[[str], str] = str,
    curves: Sequence[tuple[str, dict[str, Any]]] = (),
) -> str:
    """The report of ``groups`` in ``fmt`` (``md`` or ``tex``); the Markdown also has the
    Figures and Timing sections of ``figures`` and ``timing`` when given, and the
    Capacity curves section of ``curves`` (``(folder relative to DIR, capacity.json)``)."""
    tex = fmt == "tex"
    ours = ours_labels()
    parts: list[str] = []
    if not tex:
        parts.append(
            "# Evaluation report\n\nValues are mean ± the half-width of its 95% "
            "confidence interval over trials (Student t; † marks mean ± std of runs "
            "written before intervals were recorded); [none] and "
            "[cbf] are the runs without and with the CBF-QP safety filter "
            "([cbf+walls]: with its corridor-wall barrier, `--filter-walls`; [mvp]: "
            "with BlueSky's modified voltage potential conflict resolution instead). "
            + PAPER_LEGEND
            + "\n"
        )
    for g in groups:
        tables = group_tables(g, ours, tex)
        if tex:
            parts += [tex_table(t) for t in tables]
            continue
        parts.append(f"## {g['title']}\n")
        trials = {f: g["runs"][f].get("trials_by_agents") for f in g["filters"]}
        parts.append(
            "Trials per aircraft count: "
            + "; ".join(f"{f}: {json.dumps(t)}" for f, t in trials.items())
            + "\n"
        )
        before = [f for f in g["filters"] if whole_flight_summary(g["runs"][f])]
        if before:
            parts.append(f"> Filter {', '.join(before)}: {WHOLE_FLIGHT_NOTE}\n")
        parts += [md_captioned(t) for t in tables]
    if not tex and curves:
        parts.append(capacity_md(curves, link))
    if not tex and figures:
        parts.append(figures_md(figures, link))
    if not tex and timing:
        parts.append(timing_md(timing))
    return "\n".join(parts) + "\n"


def report_paths(prefix: Path, formats: Sequence[str], what: str) -> dict[str, Path]:
    """``{format: PREFIX.md / PREFIX.tex}``; ConfigError naming ``what`` when they cannot be
    written: the prefix is a folder or an existing file other than those, one of them is
    a folder, or their folder cannot be created or written."""
    prefix = Path(prefix)
    if prefix.is_dir() or prefix.name in ("", ".", ".."):
        raise ConfigError(
            f"{what} is a folder; --out takes a file prefix (PREFIX.md, PREFIX.tex are written)"
        )
    paths = {fmt: prefix.with_suffix(".md" if fmt == "md" else ".tex") for fmt in formats}
    if os.path.lexists(prefix) and prefix not in paths.values():
        raise ConfigError(
            f"{what} is an existing file; --out takes a file prefix "
            "(PREFIX.md, PREFIX.tex are written)"
        )
    for p in paths.values():
        if os.path.lexists(p) and not p.is_file():
            raise ConfigError(f"{what}: {p} exists and is not a file")
    check_out_folder(prefix.parent, what)
    return paths


def write_report(
    root: Path, out_prefix: Path | None = None, formats: Sequence[str] = ("md", "tex")
) -> dict[str, Path]:
    """Write the report of the eval folders under ``root`` to ``out_prefix`` (default
    ``root/report``) ``.md`` / ``.tex``, with the Figures and Timing sections of
    ``root/figures.json`` and ``root/timing.json`` when there; every input and output is
    checked first."""
    root = Path(root)
    curves = [
        (Path(os.path.relpath(p, root)).as_posix(), c) for p, c in read_curves(input_folder(root))
    ]
    try:
        groups = group_runs(find_summaries(root))
    except ConfigError:
        if not curves:
            raise
        groups = []
    prefix = Path(out_prefix) if out_prefix else root / "report"
    paths = report_paths(
        prefix,
        formats,
        f"--out {str(prefix)!r}" if out_prefix else f"{str(prefix)!r} (the default --out)",
    )
    figures = read_figure_index(root) if "md" in formats else None
    timing = read_timing(root) if "md" in formats else None

    def link(file: str) -> str:
        return Path(os.path.relpath(root / file, prefix.parent)).as_posix()

    texts = {fmt: render(groups, fmt, figures, timing, link, curves) for fmt in formats}
    for fmt, p in paths.items():
        atomic_write_text(p, texts[fmt])
    return paths


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report",
        help="tables (Markdown and LaTeX) from eval folders",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("dir", metavar="DIR", help="an eval output folder or a folder above several")
    p.add_argument("--format", choices=("md", "tex", "both"), default="both")
    p.add_argument(
        "--out",
        default=None,
        metavar="PREFIX",
        help="output path without suffix (default: DIR/report)",
    )
    p.add_argument("--print", action="store_true", help="also print the Markdown")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    formats = ("md", "tex") if args.format == "both" else (args.format,)
    written = write_report(Path(args.dir), Path(args.out) if args.out else None, formats)
    for p in written.values():
        print(f"wrote {p}")
    if args.print and "md" in written:
        print(written["md"].read_text())
    return 0
