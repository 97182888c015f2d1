"""``layered-atm report DIR``: tables like the paper's (Markdown and LaTeX) from eval folders.

``DIR`` is one ``eval`` output folder or any folder above several (``reproduce`` writes one
per scenario, traffic mix and filter). Runs that differ only in ``--filter`` are put side
by side. Per group of runs:

* the paper metrics per aircraft count (Tables II-V), with the paper's numbers next to
  ours for the built-in networks (homogeneous traffic; the paper has no filter);
* the extras (exact I%, minimum separation, NMAC count, filter activity, travel time
  against free-flow time, throughput against its upper bound);
* per route (Table VI) for the largest aircraft count: shortest and actual distance and
  average speed.

Values are ``mean ± ci95`` over trials (the half-width of the mean's 95% confidence
interval, :func:`experiments.evaluate.trial_stats`). A ``summary.json`` that is not a
valid summary is skipped with a warning naming it, as long as another one is valid.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from experiments.evaluate import filter_label, is_stat, validate_summary
from experiments.trials import atomic_write_text
from layered_atm.validation import ConfigError

# Paper Tables II-V: (C%, S%, avg speed kt, I%) per aircraft count (homogeneous, no filter).
PAPER_TABLES: dict[str, dict[int, tuple[float, float, float, float]]] = {
    "merge": {10: (99, 99, 173.4, 1.25), 20: (99, 99, 173.3, 1.64), 30: (99, 99, 173.1, 1.83),
              40: (99, 90, 174.5, 1.48)},
    "double_merge": {10: (99, 96, 171.9, 4.76), 20: (99, 92, 172.2, 4.63),
                     30: (98, 89, 172.3, 5.16), 40: (98, 88, 168.2, 5.78)},
    "split_merge": {10: (99, 99, 173.7, 0.61), 20: (99, 98, 171.2, 0.57),
                    30: (99, 98, 173.9, 0.52), 40: (99, 98, 174.6, 0.97)},
    "combined": {10: (98, 99, 171.4, 3.7), 20: (98, 99, 171.9, 4.2), 30: (97, 98, 172.8, 3.6),
                 40: (96, 97, 173.2, 3.3)},
}
# Paper Table VI (combined, 40 aircraft): route -> (shortest km, actual km, speed kt).
PAPER_ROUTES: dict[str, tuple[float, float, float]] = {
    "R1": (13.8, 14.6, 174.2), "R2": (13.8, 14.4, 170.0), "R3": (10.3, 11.3, 163.0),
    "R4": (10.3, 11.1, 167.0), "R5": (10.7, 11.8, 155.3), "R6": (10.7, 11.7, 162.4),
    "R7": (10.7, 11.6, 163.5), "R8": (10.7, 11.8, 169.2),
}
PAPER_TABLE_NO = {"merge": "II", "double_merge": "III", "split_merge": "IV", "combined": "V"}

MAIN = (("conformance_pct", "C%", 1), ("completion_pct", "S%", 1),
        ("avg_speed_kt", "Avg. speed (kt)", 1), ("intervention_pct", "I%", 2))
EXTRAS = (("intervention_exact_pct", "I% exact", 2), ("min_separation_km", "min sep (km)", 3),
          ("nmac_count", "NMAC", 2), ("filter_intervention_pct", "filter mod %", 1),
          ("filter_infeasible_pct", "filter infeasible %", 2),
          ("filter_infeasible_count", "infeasible QPs", 1),
          ("filter_mean_abs_delta_omega_radps", "mean abs dω (rad/s)", 4),
          ("filter_mean_abs_delta_a_mps2", "mean abs da (m/s²)", 3),
          ("travel_time_ratio", "travel / free-flow", 3),
          ("throughput_peak_per_min", "peak exits/min", 1),
          ("throughput_bound_peak_per_min", "bound exits/min", 1))
ROUTE_COLS = (("shortest_km", "shortest (km)", 2), ("actual_km", "actual (km)", 2),
              ("speed_kt", "speed (kt)", 1))
FILTER_ORDER = ("none", "cbf", "cbf+walls")
SCENARIO_ORDER = ("single", "merge", "double_merge", "split_merge", "combined")
T = TypeVar("T")


def _is_stat(st: Any) -> bool:
    return is_stat(st) and all(
        v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v))
        for v in st.values())


def _report_key_errors(d: dict[str, Any]) -> list[str]:
    """What is wrong with the optional summary keys the report reads (validate_summary
    checks the contract's own)."""
    errs = [f"{k!r} must be a string" for k in ("network", "spawn", "route_assignment")
            if d.get(k) is not None and not isinstance(d[k], str)]
    if d.get("num_slow") is not None and not isinstance(d["num_slow"], dict):
        errs.append("'num_slow' must be an object")
    routes = d.get("routes") or {}
    if not (isinstance(routes, dict) and all(
            isinstance(by_route, dict) and all(
                isinstance(r, dict) and all(_is_stat(r[k]) for k, _, _ in ROUTE_COLS if k in r)
                for r in by_route.values())
            for by_route in routes.values())):
        errs.append("'routes' must map aircraft counts to routes to {'mean', 'std'} statistics")
    return errs


def read_summary(path: Path) -> dict[str, Any]:
    """The summary in ``path``; ConfigError naming the file when it cannot be read, is not
    JSON (e.g. truncated) or is not a valid summary."""
    try:
        d = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror or type(exc).__name__})") \
            from None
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
        raise ConfigError(f"{root}: not a folder (give an eval output folder or one above "
                          "several)")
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
    paths = [root / "summary.json"] if (root / "summary.json").is_file() else \
        sorted(root.rglob("summary.json"))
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
    return (s["scenario"], s["controller"], s["dynamics"], s.get("spawn"),
            json.dumps(s.get("num_slow", {}), sort_keys=True), s.get("route_assignment"))


def group_title(s: dict[str, Any]) -> str:
    slow = s.get("num_slow") or {}
    het = "homogeneous" if not any(slow.values()) else \
        "heterogeneous (" + ", ".join(f"{v} of {k}" for k, v in slow.items()) + " at 140 kt)"
    return (f"{scenario_name(s)} - {s['controller']} controller, {het}, dynamics "
            f"{s['dynamics']}, spawn {s.get('spawn', '?')}")


def group_runs(items: Sequence[tuple[Path, dict[str, Any]]]) -> list[dict[str, Any]]:
    groups: dict[tuple, dict[str, Any]] = {}
    for path, s in items:
        g = groups.setdefault(group_key(s), {"title": group_title(s), "runs": {}, "paths": {},
                                             "first": s})
        g["runs"][filter_label(s)] = s
        g["paths"][filter_label(s)] = path
    for g in groups.values():
        g["filters"] = [f for f in FILTER_ORDER if f in g["runs"]]

    def order(g: dict[str, Any]) -> tuple:
        s = g["first"]
        name = scenario_name(s)
        rank = SCENARIO_ORDER.index(name) if name in SCENARIO_ORDER else len(SCENARIO_ORDER)
        return (rank, name, any((s.get("num_slow") or {}).values()), g["title"])

    return sorted(groups.values(), key=order)


def _fmt(st: dict[str, Any] | None, digits: int, tex: bool = False) -> str:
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
    s = group["first"]
    slow = s.get("num_slow") or {}
    if any(slow.values()):
        return None
    return PAPER_TABLES.get(scenario_name(s))


def _counts(group: dict[str, Any]) -> list[int]:
    ns: set[int] = set()
    for s in group["runs"].values():
        ns.update(int(n) for n in s["results"])
    return sorted(ns)


def table_rows(group: dict[str, Any], cols: Sequence[tuple[str, str, int]], paper: bool,
               tex: bool = False) -> tuple[list[str], list[list[str]]]:
    ref = _paper_ref(group) if paper else None
    head = ["#"]
    for _, label, _ in cols:
        for f in group["filters"]:
            head.append(f"{label} [{f}]")
        if ref:
            head.append(f"{label} [paper]")
    rows = []
    for n in _counts(group):
        row = [str(n)]
        for i, (key, _, d) in enumerate(cols):
            for f in group["filters"]:
                row.append(_fmt(group["runs"][f]["results"].get(str(n), {}).get(key), d, tex))
            if ref:
                v = ref.get(n)
                row.append("--" if v is None else f"{v[i]:g}")
        rows.append(row)
    return head, rows


def long_rows(group: dict[str, Any], cols: Sequence[tuple[str, str, int]], tex: bool = False
              ) -> tuple[list[str], list[list[str]]]:
    """One row per (aircraft count, filter): for tables with many columns."""
    head = ["#", "filter"] + [label for _, label, _ in cols]
    rows = []
    for n in _counts(group):
        for f in group["filters"]:
            res = group["runs"][f]["results"].get(str(n), {})
            rows.append([str(n), f] + [_fmt(res.get(k), d, tex) for k, _, d in cols])
    return head, rows


def route_rows(group: dict[str, Any], tex: bool = False) -> tuple[int | None, list[str],
                                                                    list[list[str]]]:
    ns = [n for n in _counts(group)
          if any(str(n) in (s.get("routes") or {}) for s in group["runs"].values())]
    if not ns:
        return None, [], []
    n = max(ns)
    ref = PAPER_ROUTES if (scenario_name(group["first"]) == "combined" and n == 40
                           and _paper_ref(group)) else None
    head = ["Route", "aircraft (all trials)"]
    for _, label, _ in ROUTE_COLS:
        head += [f"{label} [{f}]" for f in group["filters"]]
        if ref:
            head.append(f"{label} [paper]")
    names: list[str] = []
    for s in group["runs"].values():
        for r in (s.get("routes") or {}).get(str(n), {}):
            if r not in names:
                names.append(r)
    rows = []
    for r in names:
        first = next(s["routes"][str(n)][r] for s in group["runs"].values()
                     if r in (s.get("routes") or {}).get(str(n), {}))
        row = [r, str(first.get("aircraft", ""))]
        for i, (key, _, d) in enumerate(ROUTE_COLS):
            for f in group["filters"]:
                st = (group["runs"][f].get("routes") or {}).get(str(n), {}).get(r, {}).get(key)
                row.append(_fmt(st, d, tex))
            if ref:
                v = ref.get(r)
                row.append("--" if v is None else f"{v[i]:g}")
        rows.append(row)
    return n, head, rows


def md_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _tex_escape(s: str) -> str:
    return (s.replace("%", r"\%").replace("#", r"\#").replace("_", r"\_")
            .replace("±", r"$\pm$").replace("ω", r"$\omega$").replace("²", "$^2$"))


def tex_table(head: Sequence[str], rows: Sequence[Sequence[str]], caption: str) -> str:
    spec = "|c||" + "c|" * (len(head) - 1)
    lines = [r"\begin{table}[ht!]", r"\centering", r"\caption{" + _tex_escape(caption) + "}",
             r"\resizebox{\linewidth}{!}{%", r"\begin{tabular}{" + spec + "}", r"\hline",
             " & ".join(_tex_escape(h) for h in head) + r" \\", r"\hline \hline"]
    lines += [" & ".join(_tex_escape(c) for c in r) + r" \\" for r in rows]
    lines += [r"\hline", r"\end{tabular}}", r"\end{table}"]
    return "\n".join(lines)


def render(groups: Sequence[dict[str, Any]], fmt: str) -> str:
    tex = fmt == "tex"
    parts: list[str] = []
    if not tex:
        parts.append("# Evaluation report\n\nValues are mean ± the half-width of its 95% "
                     "confidence interval over trials (Student t; † marks mean ± std of runs "
                     "written before intervals were recorded); [none] and "
                     "[cbf] are the runs without and with the CBF-QP safety filter "
                     "([cbf+walls]: with its corridor-wall barrier, `--filter-walls`), [paper] "
                     "the paper's numbers (learned policy, no filter, homogeneous).\n")
    for g in groups:
        title = g["title"]
        ref_no = PAPER_TABLE_NO.get(scenario_name(g["first"]))
        main_head, main_rows = table_rows(g, MAIN, paper=True, tex=tex)
        ex_head, ex_rows = long_rows(g, EXTRAS, tex=tex)
        n, r_head, r_rows = route_rows(g, tex=tex)
        if tex:
            parts.append(tex_table(main_head, main_rows, f"{title}: paper metrics"
                                   + (f" (cf. Table {ref_no})" if ref_no else "")))
            parts.append(tex_table(ex_head, ex_rows, f"{title}: extras"))
            if r_rows:
                parts.append(tex_table(r_head, r_rows, f"{title}: by route, {n} aircraft "
                                       "(cf. Table VI)"))
        else:
            parts.append(f"## {title}\n")
            trials = {f: g["runs"][f].get("trials_by_agents") for f in g["filters"]}
            parts.append("Trials per aircraft count: " + "; ".join(
                f"{f}: {json.dumps(t)}" for f, t in trials.items()) + "\n")
            parts.append("Paper metrics" + (f" (cf. Table {ref_no})" if ref_no else "") + ":\n")
            parts.append(md_table(main_head, main_rows) + "\n")
            parts.append("Extras:\n")
            parts.append(md_table(ex_head, ex_rows) + "\n")
            if r_rows:
                parts.append(f"By route, {n} aircraft (cf. Table VI):\n")
                parts.append(md_table(r_head, r_rows) + "\n")
    return "\n".join(parts) + "\n"


def report_paths(prefix: Path, formats: Sequence[str], what: str) -> dict[str, Path]:
    """``{format: PREFIX.md / PREFIX.tex}``; ConfigError naming ``what`` when they cannot be
    written: the prefix is a folder or an existing file other than those, one of them is
    a folder, or their folder cannot be created or written."""
    prefix = Path(prefix)
    if prefix.is_dir() or prefix.name in ("", ".", ".."):
        raise ConfigError(f"{what} is a folder; --out takes a file prefix (PREFIX.md, "
                          "PREFIX.tex are written)")
    paths = {fmt: prefix.with_suffix(".md" if fmt == "md" else ".tex") for fmt in formats}
    if os.path.lexists(prefix) and prefix not in paths.values():
        raise ConfigError(f"{what} is an existing file; --out takes a file prefix "
                          "(PREFIX.md, PREFIX.tex are written)")
    for p in paths.values():
        if os.path.lexists(p) and not p.is_file():
            raise ConfigError(f"{what}: {p} exists and is not a file")
    check_out_folder(prefix.parent, what)
    return paths


def write_report(root: Path, out_prefix: Path | None = None, formats: Sequence[str] = ("md", "tex"),
                 extra_md: str = "") -> dict[str, Path]:
    """Write the report of the eval folders under ``root`` to ``out_prefix`` (default
    ``root/report``) ``.md`` / ``.tex``; every input and output is checked first."""
    groups = group_runs(find_summaries(root))
    prefix = Path(out_prefix) if out_prefix else Path(root) / "report"
    paths = report_paths(prefix, formats, f"--out {str(prefix)!r}" if out_prefix
                         else f"{str(prefix)!r} (the default --out)")
    texts = {fmt: render(groups, fmt) for fmt in formats}
    if "md" in texts and extra_md:
        texts["md"] += "\n" + extra_md
    for fmt, p in paths.items():
        atomic_write_text(p, texts[fmt])
    return paths


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("report", help="tables (Markdown and LaTeX) from eval folders",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("dir", metavar="DIR", help="an eval output folder or a folder above several")
    p.add_argument("--format", choices=("md", "tex", "both"), default="both")
    p.add_argument("--out", default=None, metavar="PREFIX",
                   help="output path without suffix (default: DIR/report)")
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
