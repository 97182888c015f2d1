"""The parts of a report around its tables: the Figures section (the paper's Figs. 7-8
rebuilt from a run's figures, then an index of every figure, read from ``figures.json``),
the Timing section (``timing.json``), and the small Markdown and ordering helpers the
report, the plots and the reproduction document share.

``figures.json`` (written by :func:`experiments.plots.write_figure_index`) lists each
figure with its path, kind and run setting; ``timing.json`` holds the wall times of an
``eval`` or ``reproduce`` run. A missing or bad file gives a warning and is skipped.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from layered_atm.validation import ConfigError

FIGURE_INDEX_VERSION = 1
FILTER_ORDER = (
    "none",
    "cbf",
    "mvp",
    "cbf+walls",
    "cbf+bearing",
    "cbf+predictive",
    "cbf+auto",
    "cbf+condition",
    "cbf+safe_set",
    "cbf+bearing+condition",
    "cbf+predictive+condition",
    "cbf+walls+bearing",
    "cbf+walls+predictive",
    "cbf+walls+bearing+condition",
)
SCENARIO_ORDER = ("single", "merge", "double_merge", "split_merge", "combined")


def md_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def network_rank(name: str) -> tuple[int, str]:
    """Sort key of a network: :data:`SCENARIO_ORDER`, then any other by name."""
    return (SCENARIO_ORDER.index(name) if name in SCENARIO_ORDER else len(SCENARIO_ORDER), name)


def filter_rank(label: str) -> tuple[int, str]:
    """Sort key of a filter label: :data:`FILTER_ORDER`, then any other (e.g. a comparison
    ``none-vs-cbf``) by name."""
    return (FILTER_ORDER.index(label) if label in FILTER_ORDER else len(FILTER_ORDER), label)


def _warn_skip(path: Path, why: str) -> None:
    print(f"warning: skipping {path}: {why}", file=sys.stderr)


def _read_json(path: Path) -> Any:  # noqa: ANN401 - any JSON value
    """The JSON in ``path``; ConfigError with the reason when it cannot be read."""
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot be read ({exc.strerror or type(exc).__name__})") from None
    except ValueError as exc:
        raise ConfigError(f"not valid JSON ({exc})") from None


FIGURE_KEYS = {
    "file": str,
    "kind": str,
    "network": str,
    "agents": int,
    "controller": str,
    "filter": str,
    "num_slow": int,
    "trial": int,
}
FIGURE_KINDS = ("traj", "heatmap", "throughput", "throughput_filters", "gif")


def _figure_entry_error(f: Any) -> str | None:  # noqa: ANN401 - any JSON value
    """What is wrong with one entry of ``figures.json`` (None when nothing is)."""
    bad = [
        key
        for key, typ in FIGURE_KEYS.items()
        if not isinstance(f, dict)
        or not isinstance(f.get(key), typ)
        or isinstance(f.get(key), bool)
    ]
    if bad:
        return f"{', '.join(bad)} missing or of the wrong type"
    if f["kind"] not in FIGURE_KINDS:
        return f"unknown kind {f['kind']!r}"
    filters = f.get("filters")
    if f["kind"] == "throughput_filters" and not (
        isinstance(filters, list) and filters and all(isinstance(x, str) for x in filters)
    ):
        return "a throughput_filters figure needs 'filters', a list of filter labels"
    return None


def read_figure_index(root: Path) -> list[dict[str, Any]] | None:
    """The figures listed in ``root/figures.json`` that exist (paths relative to
    ``root``), or None without one; a bad index, or a listed file that is missing, is
    skipped with a warning."""
    path = Path(root) / "figures.json"
    if not path.is_file():
        return None
    try:
        d = _read_json(path)
        figs = d.get("figures") if isinstance(d, dict) else None
        if not isinstance(figs, list) or d.get("version") != FIGURE_INDEX_VERSION:
            raise ConfigError(
                f"not a figure index (version {FIGURE_INDEX_VERSION} object with a 'figures' list)"
            )
        for k, f in enumerate(figs):
            why = _figure_entry_error(f)
            if why:
                raise ConfigError(f"figure {k}: {why}")
    except ConfigError as exc:
        _warn_skip(path, str(exc))
        return None
    present = []
    for f in figs:
        if (Path(root) / f["file"]).is_file():
            present.append(f)
        else:
            _warn_skip(Path(root) / f["file"], "listed in figures.json but missing")
    return present


REPRODUCE_TIMING = ("elapsed_s", "trials_s", "plots_s", "trials_total", "trials_run", "workers")
EVAL_TIMING = ("elapsed_s", "trials_run", "trials_resumed", "workers")


def read_timing(root: Path) -> dict[str, Any] | None:
    """``root/timing.json`` (of ``reproduce`` or of ``eval``), or None without one; one
    that is neither is skipped with a warning."""
    path = Path(root) / "timing.json"
    if not path.is_file():
        return None
    try:
        t = _read_json(path)
        if not isinstance(t, dict) or not any(
            all(_is_number(t.get(k)) for k in keys) for keys in (REPRODUCE_TIMING, EVAL_TIMING)
        ):
            raise ConfigError(
                "not the timing of reproduce or eval (numbers "
                f"{', '.join(REPRODUCE_TIMING)} or {', '.join(EVAL_TIMING)})"
            )
    except ConfigError as exc:
        _warn_skip(path, str(exc))
        return None
    return t


def _is_number(x: Any) -> bool:  # noqa: ANN401
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def timing_md(t: dict[str, Any]) -> str:
    """The Timing section of a ``timing.json``."""
    if all(_is_number(t.get(k)) for k in REPRODUCE_TIMING):
        return (
            "## Timing\n\n"
            f"{t['trials_total']} trials ({t['trials_run']} run now) on {t['workers']} "
            f"workers: trials {t['trials_s']:.0f} s, plots {t['plots_s']:.0f} s, total "
            f"{t['elapsed_s']:.0f} s{' (--quick)' if t.get('quick') is True else ''}.\n"
        )
    total = t.get("trial_wall_s_total")
    return (
        "## Timing\n\n"
        f"{t['trials_run']} trials run now, {t['trials_resumed']} resumed, on "
        f"{t['workers']} workers: {t['elapsed_s']:.0f} s"
        + (f" (trial wall time {total:.0f} s in all)" if _is_number(total) else "")
        + ".\n"
    )


def _setting(f: dict[str, Any]) -> str:
    """``controller, dynamics, spawn, traffic`` of a figure-index entry."""
    return (
        f"{f['controller']} controller, dynamics {f.get('dynamics', '?')}, spawn "
        f"{f.get('spawn', '?')}, {f.get('traffic') or 'deterministic'} traffic"
    )


def _pick(
    figs: Sequence[dict[str, Any]], kind: str, agents: int, het: bool, filt: str | None = None
) -> dict[str, Any] | None:
    """The first figure of ``kind`` at ``agents`` aircraft, homogeneous or not, with
    filter ``filt`` (any when None)."""
    return next(
        (
            f
            for f in figs
            if f["kind"] == kind
            and f["agents"] == agents
            and bool(f["num_slow"]) == het
            and (filt is None or f["filter"] == filt)
        ),
        None,
    )


PAPER_FIGURES = (
    (
        "7",
        False,
        "AAM corridor navigation performance in the combined corridor "
        "scenario of 18 total corridors, homogeneous agents (v_max = 175 kt)",
    ),
    (
        "8",
        True,
        "AAM corridor navigation performance in the combined corridor "
        "scenario of 18 total corridors with heterogeneous speed agents (some at "
        "140 kt; black squares mark their starting positions)",
    ),
)
PAPER_FIGURE_N = 10  # the paper's Figs. 7-8: N = 10 agents
PAPER_THROUGHPUT_N = 40  # its text discusses the throughput of Fig. 7c at 40 aircraft


def _paper_figure(
    figs: Sequence[dict[str, Any]], no: str, het: bool, caption: str, link: Callable[[str], str]
) -> str:
    """The paper's Fig. ``no`` from ``figs`` (one setting of the combined network), or
    "" when they have none of its panels."""
    ns = sorted({f["agents"] for f in figs if bool(f["num_slow"]) == het})
    if not ns:
        return ""
    n = PAPER_FIGURE_N if PAPER_FIGURE_N in ns else ns[0]
    f0 = figs[0]
    head = (
        f"### Fig. {no} (paper), reproduced: {caption}. N = {n}"
        + ("" if n == PAPER_FIGURE_N else f" (the paper: {PAPER_FIGURE_N})")
        + f"; {_setting(f0)}\n"
    )
    parts = [head]
    for letter, kind, what in (
        ("a", "traj", "trajectories coloured by speed"),
        ("b", "heatmap", "average speed per corridor segment"),
    ):
        f = _pick(figs, kind, n, het, "none") or _pick(figs, kind, n, het)
        if f:
            parts.append(
                f"({letter}) {what}, filter {f['filter']}:\n\n"
                f"![Fig. {no}{letter}]({link(f['file'])})\n"
            )
    for m in [n] + (
        [PAPER_THROUGHPUT_N] if PAPER_THROUGHPUT_N in ns and n != PAPER_THROUGHPUT_N else []
    ):
        f = _pick(figs, "throughput_filters", m, het) or _pick(figs, "throughput", m, het, "none")
        if not f:
            continue
        side = f"filter {f['filter']}"
        if f["kind"] == "throughput_filters":
            side = f"side by side, filter {f['filter'].replace('-vs-', ' | ')}" + (
                " (the left panel, no filter, is the paper's setting; the others are ours)"
                if f["filters"][0] == "none"
                else " (ours)"
            )
        extra = "" if m == n else " (the count the paper's text discusses)"
        parts.append(
            f"(c) exit throughput, {m} aircraft{extra}, {side}: exits per minute "
            "(60 s window) against their bound and the 175 kt free-flow reference "
            "(above), cumulative exits against their bound (below):\n\n"
            f"![Fig. {no}c, {m} aircraft]({link(f['file'])})\n"
        )
    return "\n".join(parts) if len(parts) > 1 else ""


INDEX_KINDS = (
    ("traj", "trajectories"),
    ("heatmap", "speed heatmap"),
    ("throughput", "throughput"),
    ("gif", "animation"),
)


def figures_md(figs: Sequence[dict[str, Any]], link: Callable[[str], str]) -> str:
    """The Figures section: the paper's Figs. 7-8 (combined network) per setting, then
    every figure per network (``link`` turns an index path into the report's link)."""
    parts = [
        "## Figures\n",
        "One saved episode (the first trial) per run and aircraft count; files are named "
        "NETWORK_Nxxx_CONTROLLER_FILTER_FLEET_tTTTT_KIND (`layered-atm plot`).\n",
    ]
    settings: dict[str, list[dict[str, Any]]] = {}
    for f in figs:
        if f["network"] == "combined":
            settings.setdefault(_setting(f), []).append(f)
    for group in settings.values():
        for no, het, caption in PAPER_FIGURES:
            text = _paper_figure(group, no, het, caption, link)
            if text:
                parts.append(text)
    parts.append("### Every figure (ours)\n")
    by_setting: dict[tuple, list[dict[str, Any]]] = {}
    for f in figs:
        by_setting.setdefault((network_rank(f["network"]), _setting(f)), []).append(f)
    head = ["#", "fleet", "filter", "trial"] + [label for _, label in INDEX_KINDS]
    for (rank, setting), group in sorted(by_setting.items()):
        rows: dict[tuple, dict[str, str]] = {}
        for f in group:
            kind = "throughput" if f["kind"] == "throughput_filters" else f["kind"]
            key = (f["agents"], f["num_slow"], filter_rank(f["filter"]), f["trial"])
            rows.setdefault(key, {})[kind] = f"[{Path(f['file']).suffix[1:]}]({link(f['file'])})"
        body = [
            [str(n), "hom" if not slow else f"het ({slow} slow)", filt, str(trial)]
            + [cells.get(kind, "") for kind, _ in INDEX_KINDS]
            for (n, slow, (_, filt), trial), cells in sorted(rows.items())
        ]
        parts.append(f"#### {rank[1]}: {setting}\n\n" + md_table(head, body) + "\n")
    return "\n".join(parts) + "\n"
