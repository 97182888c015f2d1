"""``layered-atm plot DIR``: figures like the paper's Figs. 7-8 from saved episodes.

For every episode saved by ``eval`` (``DIR/episodes/*.npz``, in DIR or any eval folder
below it), writes PNG files to ``--out`` (default ``DIR/plots``), each named after its run
(:func:`figure_stem`): ``NETWORK_Nxxx_CONTROLLER_FILTER_FLEET_tTTTT_KIND``, e.g.
``combined_N010_marl_none_hom_t0000_traj.png`` (``FILTER``: ``none``, ``cbf``,
``cbf-walls``; ``FLEET``: ``hom``, or ``hetK`` with K aircraft at 140 kt). Two episodes that
would get the same name (eval folders that differ in something else, e.g. dynamics) get
their eval folder's path below DIR appended (``..._t0000_<folder>_traj.png``). Kinds:

* ``traj`` - each aircraft's trajectory coloured by its instantaneous speed (purple
  fast, yellow slow as in the paper); black squares mark the start of slow (140 kt)
  aircraft;
* ``heatmap`` - average speed over corridor segments, the gaps between consecutive
  corridors, the approach zones before the entry corridors and the exit legs (each
  sample goes to the nearest segment centre line);
* ``throughput`` - above, exits per minute (60 s sliding window) against their bound
  (:func:`~layered_atm.flow_metrics.throughput_bound_curves`: no aircraft can exit before
  its fastest possible flight from its spawn) and the paper's free-flow reference (every
  aircraft at 175 kt along its route from its spawn time, not a bound); below, the
  cumulative exits A(t) against their bound B(t), which they never exceed;
* ``.gif`` - an animation of the episode (the first episode per folder by default).

Where the same episode (same network, aircraft count, trial, seed and every other
setting) was saved without and with the filter, one more figure puts their throughput
side by side, one panel per filter: ``FILTER`` is then e.g. ``none-vs-cbf``
(``combined_N010_marl_none-vs-cbf_hom_t0000_throughput.png``).

Matplotlib with the Agg backend; the GIF is written with Pillow.

An eval folder whose ``summary.json``, or an episode file, cannot be read is skipped with
a warning naming it, as long as something else can be plotted. Each figure is written
atomically; the figure folder is created only to write to it, and a run that fails
removes what it wrote. :func:`write_figure_index` lists the figures written
(``figures.json``, read by ``layered-atm report``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from experiments.evaluate import filter_label
from experiments.report import (
    check_out_folder,
    input_folder,
    keep_good,
    read_summary,
    scenario_name,
)
from experiments.report_figures import FIGURE_INDEX_VERSION, filter_rank
from experiments.trials import TrialSpec, atomic_write_text, env_config, load_episode
from layered_atm.flow_metrics import (
    earliest_exit_times_s,
    free_flow_time_s,
    step_start_positions,
    throughput_bound_curves,
    throughput_curves,
)
from layered_atm.network import load_network
from layered_atm.units import KT_TO_MPS, MPS_TO_KT
from layered_atm.validation import ConfigError

# what to animate: "first" (episode per eval folder), "all", "none", or a function of the
# folder's summary giving one of those
GifChoice = str | Callable[[dict[str, Any]], str]
V_SLOW_KT = 110.0  # colour scale bottom (paper Figs. 7-8: yellow = 110 kt)


def _mpl() -> Any:  # noqa: ANN401 - the matplotlib package
    """matplotlib with the file-only Agg backend, loaded on first use: the one place this
    module imports it (only plotting needs it, and loading it costs about 0.4 s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.animation
    import matplotlib.collections
    import matplotlib.colors
    import matplotlib.patches
    import matplotlib.pyplot  # noqa: F401 - registers the submodules on the package

    return matplotlib


def _plt() -> Any:  # noqa: ANN401 - matplotlib.pyplot
    return _mpl().pyplot


def corridor_polygon(c: Any) -> np.ndarray:
    e, x = np.array(c.entry_km), np.array(c.exit_km)
    u = (x - e) / np.linalg.norm(x - e)
    n = np.array([-u[1], u[0]]) * c.width_km / 2
    return np.array([e + n, x + n, x - n, e - n])


def draw_network(ax: Any, net: Any, labels: bool = True) -> None:
    Polygon = _mpl().patches.Polygon

    if net is None or net.randomized:
        return
    for c in net.corridors:
        ax.add_patch(Polygon(corridor_polygon(c), closed=True, fill=False, ec="0.4", lw=0.8))
        if labels:
            m = (np.array(c.entry_km) + np.array(c.exit_km)) / 2
            ax.annotate(c.id, m, fontsize=6, color="0.3", ha="center", va="center")


def segments(net: Any, rec: Any, approach_km: float = 1.0) -> list[dict[str, Any]]:
    """Corridors, inter-corridor gaps, approach zones and exit legs as centre lines (km)."""
    segs: list[dict[str, Any]] = []
    for c in net.corridors:
        segs.append(
            {
                "name": c.id,
                "a": np.array(c.entry_km),
                "b": np.array(c.exit_km),
                "w": c.width_km,
                "kind": "corridor",
            }
        )
    seen: set[tuple[str, str]] = set()
    for k, route in enumerate(net.routes):
        for p, q in zip(route, route[1:]):
            if (p, q) in seen:
                continue
            seen.add((p, q))
            a, b = np.array(net.corridor(p).exit_km), np.array(net.corridor(q).entry_km)
            segs.append({"name": f"{p}-{q}", "a": a, "b": b, "w": 0.15, "kind": "gap"})
        last = route[-1]
        if ("goal", last) not in seen:
            seen.add(("goal", last))
            segs.append(
                {
                    "name": f"{last}-goal",
                    "a": np.array(net.corridor(last).exit_km),
                    "b": np.array(net.final_goal_km(k)),
                    "w": 0.15,
                    "kind": "gap",
                }
            )
    for cid in net.entry_corridors:
        c = net.corridor(cid)
        e = np.array(c.entry_km)
        u = (np.array(c.exit_km) - e) / c.length_km
        segs.append(
            {
                "name": f"approach {cid}",
                "a": e - approach_km * u,
                "b": e,
                "w": 0.15,
                "kind": "approach",
            }
        )
    return segs


def _point_segment_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    q = a + t[:, None] * ab
    return np.hypot(*(p - q).T)


def segment_speeds(net: Any, recs: list[Any], approach_km: float = 1.0) -> list[dict[str, Any]]:
    """Mean speed (kt) of the samples nearest each segment (see module docstring)."""

    segs = segments(net, recs[0], approach_km)
    pts, spd = [], []
    for r in recs:
        pts.append(r.pos[r.active] / 1000.0)
        spd.append(r.speed[r.active] * MPS_TO_KT)
    p = np.concatenate(pts) if pts else np.zeros((0, 2))
    v = np.concatenate(spd) if spd else np.zeros(0)
    if not p.size:
        return segs
    d = np.stack([_point_segment_dist(p, s["a"], s["b"]) for s in segs], axis=1)
    near = d.argmin(1)
    for k, s in enumerate(segs):
        sel = near == k
        s["speed_kt"] = float(v[sel].mean()) if sel.any() else float("nan")
        s["samples"] = int(sel.sum())
    return segs


def _norm(recs: list[Any]):  # noqa: ANN202
    Normalize = _mpl().colors.Normalize

    vmax = max(float(np.max(r.v_max_mps)) for r in recs) * MPS_TO_KT
    vs = np.concatenate([r.speed[r.active] for r in recs]) * MPS_TO_KT
    lo = V_SLOW_KT
    if vs.size and np.percentile(vs, 5) < lo:
        lo = float(np.floor(np.percentile(vs, 5) / 10.0) * 10.0)
    return Normalize(vmin=lo, vmax=max(vmax, lo + 1.0))


def _finish_map(
    plt: Any, fig: Any, ax: Any, mappable: Any, label: str, title: str, path: Path
) -> None:
    """Colour bar, equal-aspect km axes, title; save the map figure and close it."""
    fig.colorbar(mappable, ax=ax, shrink=0.8, label=label)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_trajectories(path: Path, net: Any, rec: Any, title: str) -> None:
    LineCollection = _mpl().collections.LineCollection

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_network(ax, net)
    norm = _norm([rec])
    start = step_start_positions(rec) / 1000.0
    end = rec.pos / 1000.0
    for n in range(rec.pos.shape[1]):
        a = rec.active[:, n]
        if not a.any():
            continue
        seg = np.stack([start[a, n], end[a, n]], axis=1)
        lc = LineCollection(seg, cmap="viridis_r", norm=norm, lw=1.4)
        lc.set_array(rec.speed[a, n] * MPS_TO_KT)
        ax.add_collection(lc)
    slow = rec.v_max_mps < rec.v_max_mps.max() - 1e-6
    if slow.any():
        ax.scatter(
            *(rec.spawn_pos[slow] / 1000.0).T,
            marker="s",
            c="k",
            s=25,
            zorder=5,
            label="slow aircraft start",
        )
        ax.legend(loc="best", fontsize=7)
    _finish_map(
        plt, fig, ax, plt.cm.ScalarMappable(norm=norm, cmap="viridis_r"), "speed (kt)", title, path
    )


def plot_heatmap(
    path: Path, net: Any, recs: list[Any], title: str, approach_km: float = 1.0
) -> None:
    Polygon = _mpl().patches.Polygon

    plt = _plt()
    segs = segment_speeds(net, recs, approach_km)
    norm = _norm(recs)
    cmap = plt.get_cmap("viridis_r")
    fig, ax = plt.subplots(figsize=(6, 6))
    for s in segs:
        a, b, w = s["a"], s["b"], s["w"]
        u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        nrm = np.array([-u[1], u[0]]) * w / 2
        poly = np.array([a + nrm, b + nrm, b - nrm, a - nrm])
        v = s.get("speed_kt", float("nan"))
        fc = "0.9" if not np.isfinite(v) else cmap(norm(v))
        ax.add_patch(Polygon(poly, closed=True, fc=fc, ec="0.3", lw=0.5))
        if s["kind"] == "corridor" and np.isfinite(v):
            m = (a + b) / 2
            ax.annotate(f"{s['name']}\n{v:.0f}", m, fontsize=5.5, ha="center", va="center")
    _finish_map(
        plt, fig, ax, plt.cm.ScalarMappable(norm=norm, cmap=cmap), "average speed (kt)", title, path
    )


def _throughput_panel(
    rate_ax: Any, exits_ax: Any, net: Any, rec: Any, cfg: Any, title: str
) -> None:
    """The throughput of ``rec`` (module docstring): exits per minute on ``rate_ax``,
    cumulative exits on ``exits_ax``; ``cfg`` is the episode's EnvConfig."""
    a_max = cfg.dynamics.a_max_mps2
    ff = free_flow_time_s(
        net, rec, cfg.goal_threshold_km, 175.0 * KT_TO_MPS, cfg.spawn_speed_kt * KT_TO_MPS, a_max
    )
    t_ref, _, reference = throughput_curves(rec, ff, 60.0)
    b = throughput_bound_curves(
        rec, earliest_exit_times_s(net, rec, cfg.goal_threshold_km, a_max), 60.0
    )
    rate_ax.plot(b["t_s"], b["per_min"], "k-", lw=1.6, label="actual")
    rate_ax.plot(b["t_s"], b["per_min_bound"], "r-", lw=1.0, alpha=0.8, label="bound")
    rate_ax.plot(t_ref, reference, "b--", lw=1.2, label="free-flow reference (175 kt, not a bound)")
    exits_ax.step(b["t_s"], b["exits"], "k-", where="post", lw=1.6, label="exits A(t)")
    exits_ax.step(
        b["t_s"],
        b["exits_bound"],
        "r-",
        where="post",
        lw=1.2,
        label="bound B(t): earliest possible exits",
    )
    rate_ax.set_title(title, fontsize=9)
    exits_ax.set_xlabel("time (s)")
    for ax in (rate_ax, exits_ax):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")


def plot_throughput(path: Path, net: Any, rec: Any, cfg: Any, title: str) -> None:
    """Exits per minute and cumulative exits against their bounds (module docstring);
    ``cfg`` is the episode's EnvConfig."""
    plt = _plt()
    fig, (rate_ax, exits_ax) = plt.subplots(2, 1, figsize=(7, 5.6), sharex=True)
    _throughput_panel(rate_ax, exits_ax, net, rec, cfg, title)
    rate_ax.set_ylabel("exits per minute (60 s window)")
    exits_ax.set_ylabel("exits so far")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_throughput_filters(
    path: Path, net: Any, panels: Sequence[tuple[str, Any, Any]], title: str
) -> None:
    """The throughput of one episode run with each filter, side by side: ``panels`` is
    ``(filter label, record, EnvConfig)`` per column, left to right; each row shares its
    y axis."""
    plt = _plt()
    fig, axes = plt.subplots(
        2, len(panels), figsize=(5.5 * len(panels), 5.8), sharex=True, sharey="row", squeeze=False
    )
    for k, (label, rec, cfg) in enumerate(panels):
        _throughput_panel(axes[0][k], axes[1][k], net, rec, cfg, f"filter: {label}")
    axes[0][0].set_ylabel("exits per minute (60 s window)")
    axes[1][0].set_ylabel("exits so far")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def animate(
    path: Path, net: Any, rec: Any, title: str, max_frames: int = 120, fps: int = 10
) -> None:
    FuncAnimation, PillowWriter = _mpl().animation.FuncAnimation, _mpl().animation.PillowWriter

    plt = _plt()
    T = rec.num_steps
    stride = max(1, int(np.ceil(T / max_frames)))
    frames = list(range(0, T, stride))
    norm = _norm([rec])
    fig, ax = plt.subplots(figsize=(5, 5))
    draw_network(ax, net, labels=False)
    pts = rec.pos[rec.active] / 1000.0 if rec.active.any() else np.zeros((1, 2))
    pad = 0.3
    ax.set_xlim(pts[:, 0].min() - pad, pts[:, 0].max() + pad)
    ax.set_ylim(pts[:, 1].min() - pad, pts[:, 1].max() + pad)
    ax.set_aspect("equal")
    sc = ax.scatter([], [], c=[], cmap="viridis_r", norm=norm, s=14)
    txt = ax.set_title(title, fontsize=8)

    def update(k: int):  # noqa: ANN202
        a = rec.active[k]
        sc.set_offsets(rec.pos[k, a] / 1000.0 if a.any() else np.zeros((0, 2)))
        sc.set_array(rec.speed[k, a] * MPS_TO_KT)
        txt.set_text(f"{title}  t = {(k + 1) * rec.dt_s:.0f} s")
        return sc, txt

    anim = FuncAnimation(fig, update, frames=frames, blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)


def eval_dirs(root: Path) -> list[Path]:
    root = input_folder(root)
    if (root / "summary.json").is_file():
        return [root]
    dirs = sorted(p.parent for p in root.rglob("summary.json"))
    if not dirs:
        raise ConfigError(f"{root}: no eval output found (run layered-atm eval first)")
    return dirs


def _episode(ep: Path, summary: dict[str, Any], net: Any) -> tuple[Any, dict[str, Any], Any]:
    """``(record, spec, EnvConfig)`` of an episode file of the eval folder of ``summary``;
    ConfigError naming the file when it cannot be plotted."""
    rec, spec = load_episode(ep)
    if spec["scenario"] != summary["scenario"]:
        raise ConfigError(
            f"{ep}: an episode of {spec['scenario']!r} in an eval folder of {summary['scenario']!r}"
        )
    if not net.randomized and not (0 <= rec.route_id.min() <= rec.route_id.max() < len(net.routes)):
        raise ConfigError(
            f"{ep}: route ids outside the {len(net.routes)} routes of {summary['scenario']!r}"
        )
    try:
        cfg = env_config(TrialSpec(**spec))
    except ConfigError as exc:
        raise ConfigError(f"{ep}: {exc}") from None
    return rec, spec, cfg


@dataclass(frozen=True)
class Figure:
    """One figure: its file, how to draw it to a path, and what it shows (``meta``: its
    entry in ``figures.json`` without the file, see :func:`write_figure_index`)."""

    path: Path
    draw: Callable[[Path], None]
    meta: dict[str, Any]


@dataclass(frozen=True)
class _Episode:
    """A saved episode ready to plot, with the names it is filed under."""

    folder: Path
    net: Any
    rec: Any
    spec: dict[str, Any]
    cfg: Any
    network: str
    gif: bool

    @property
    def filter(self) -> str:
        return filter_label(self.spec)

    def meta(self, kind: str, filt: str | None = None) -> dict[str, Any]:
        s = self.spec
        return {
            "kind": kind,
            "network": self.network,
            "scenario": s["scenario"],
            "agents": s["agents"],
            "controller": s["controller"],
            "filter": filt or self.filter,
            "num_slow": s["num_slow"],
            "trial": s["trial"],
            "dynamics": s["dynamics"],
            "spawn": s["spawn"],
            "traffic": s["traffic"],
        }

    def stem(self, filt: str | None = None) -> str:
        s = self.spec
        return figure_stem(
            self.network,
            s["agents"],
            s["controller"],
            filt or self.filter,
            s["num_slow"],
            s["trial"],
        )


def figure_stem(
    network: str, agents: int, controller: str, filt: str, num_slow: int, trial: int
) -> str:
    """``NETWORK_Nxxx_CONTROLLER_FILTER_FLEET_tTTTT`` (module docstring); ``filt`` is a
    filter label (``cbf+walls`` is written ``cbf-walls``) or several joined by ``-vs-``;
    ``network`` and ``controller`` are kept to letters, digits, ``_``, ``.`` and ``-``."""
    fleet = f"het{num_slow}" if num_slow else "hom"
    return (
        f"{_file_part(network)}_N{agents:03d}_{_file_part(controller)}"
        f"_{filt.replace('+', '-')}_{fleet}_t{trial:04d}"
    )


def _file_part(name: str) -> str:
    """``name`` with every run of characters other than letters, digits, ``_``, ``.`` and
    ``-`` replaced by ``-`` (a network's name is free text)."""
    return re.sub(r"[^\w.-]+", "-", name, flags=re.ASCII).strip("-") or "network"


def _folder_tag(d: Path, root: Path) -> str:
    """The eval folder ``d`` as a file-name part: its path below ``root`` with ``-`` for
    the separators (its own name when it is ``root``)."""
    rel = d.relative_to(root) if d != root and d.is_relative_to(root) else Path(d.name)
    return "-".join(rel.parts)


def _episodes(d: Path, gif: GifChoice, problems: list[str]) -> list[_Episode]:
    """The plottable episodes of eval folder ``d``; what cannot be read is added to
    ``problems``."""
    eps = sorted((d / "episodes").glob("*.npz"))
    if not eps:
        return []
    try:
        summary = read_summary(d / "summary.json")
        try:
            net = load_network(summary["scenario"])
        except ConfigError as exc:
            raise ConfigError(f"{d / 'summary.json'}: {exc}") from None
    except ConfigError as exc:
        problems.append(str(exc))
        return []
    which = gif(summary) if callable(gif) else gif
    out: list[_Episode] = []
    for ep in eps:
        try:
            rec, spec, cfg = _episode(ep, summary, net)
        except ConfigError as exc:
            problems.append(str(exc))
            continue
        out.append(
            _Episode(
                d,
                net,
                rec,
                spec,
                cfg,
                scenario_name(summary),
                which == "all" or (which == "first" and not out),
            )
        )
    return out


def _title(e: _Episode, filt: str) -> str:
    s = e.spec
    return f"{e.network} N={s['agents']} {s['controller']} filter={filt} slow={s['num_slow']}"


def _run_figures(eps: Sequence[_Episode], root: Path, odir: Path) -> list[Figure]:
    """Trajectory, throughput, heatmap (and GIF) figures of each episode."""
    clashes = Counter(e.stem() for e in eps)
    figs: list[Figure] = []
    for e in eps:
        stem = e.stem()
        if clashes[stem] > 1:
            stem += "_" + _folder_tag(e.folder, root)
        title = _title(e, e.filter)
        figs.append(
            Figure(
                odir / f"{stem}_traj.png",
                partial(plot_trajectories, net=e.net, rec=e.rec, title=title),
                e.meta("traj"),
            )
        )
        if not e.net.randomized:
            figs.append(
                Figure(
                    odir / f"{stem}_throughput.png",
                    partial(plot_throughput, net=e.net, rec=e.rec, cfg=e.cfg, title=title),
                    e.meta("throughput"),
                )
            )
            figs.append(
                Figure(
                    odir / f"{stem}_heatmap.png",
                    partial(plot_heatmap, net=e.net, recs=[e.rec], title=title),
                    e.meta("heatmap"),
                )
            )
        if e.gif:
            figs.append(
                Figure(
                    odir / f"{stem}.gif",
                    partial(animate, net=e.net, rec=e.rec, title=title),
                    e.meta("gif"),
                )
            )
    return figs


def _filter_figures(eps: Sequence[_Episode], root: Path, odir: Path) -> list[Figure]:
    """One side-by-side throughput figure per episode saved with several filters (the
    first episode of each filter where eval folders repeat one)."""
    groups: dict[str, dict[str, _Episode]] = {}
    for e in eps:
        if e.net.randomized:
            continue
        ident = {
            k: v
            for k, v in e.spec.items()
            if k
            not in (
                "filter",
                "filter_walls",
                "evasion",
                "evade_trigger",
                "filter_gamma",
                "filter_barrier",
                "save_episode",
            )
        }
        groups.setdefault(json.dumps([e.network, ident], sort_keys=True), {}).setdefault(
            e.filter, e
        )
    sets = []
    for by_filter in groups.values():
        ordered = [by_filter[f] for f in sorted(by_filter, key=filter_rank)]
        if len(ordered) > 1:
            sets.append((ordered[0].stem("-vs-".join(e.filter for e in ordered)), ordered))
    clashes = Counter(stem for stem, _ in sets)
    figs = []
    for stem, ordered in sets:
        first = ordered[0]
        if clashes[stem] > 1:
            stem += "_" + _folder_tag(first.folder, root)
        filters = [e.filter for e in ordered]
        meta = first.meta("throughput_filters", "-vs-".join(filters))
        meta["filters"] = filters
        title = _title(first, " vs ".join(filters)) + ": throughput"
        figs.append(
            Figure(
                odir / f"{stem}_throughput.png",
                partial(
                    plot_throughput_filters,
                    net=first.net,
                    panels=[(e.filter, e.rec, e.cfg) for e in ordered],
                    title=title,
                ),
                meta,
            )
        )
    return figs


@contextmanager
def _atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) that replaces it on success."""
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def plot_runs(
    dirs: Sequence[Path], root: Path, odir: Path, gif: GifChoice = "first", what: str | None = None
) -> list[Figure]:
    """Plot every saved episode of the eval folders ``dirs`` (below ``root``, which names
    them where file names clash) into ``odir``; returns the figures written. ``gif``:
    ``"first"``, ``"all"`` or ``"none"``, or a function of a folder's summary giving one
    of those. Inputs and the output folder are checked before anything is written (see
    the module docstring); ``what`` names the output folder in errors."""
    root = Path(root)
    check_out_folder(odir, what or f"{str(odir)!r}")
    problems: list[str] = []
    eps = [e for d in dirs for e in _episodes(d, gif, problems)]
    figs = _run_figures(eps, root, odir) + _filter_figures(eps, root, odir)
    keep_good(
        figs,
        problems,
        f"{root}: no episode could be plotted"
        if problems
        else f"{root}: no saved episodes (eval --save-episodes K, K >= 1)",
    )
    created = [p for p in (odir, *odir.parents) if not os.path.lexists(p)]
    written: list[Figure] = []
    try:
        odir.mkdir(parents=True, exist_ok=True)
        for fig in figs:
            with _atomic_path(fig.path) as tmp:
                fig.draw(tmp)
            written.append(fig)
    except BaseException:
        for fig in written:
            fig.path.unlink(missing_ok=True)
        for d in created:  # deepest first
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
        raise
    return written


def plot_dir(root: Path, out: Path | None = None, gif: GifChoice = "first") -> list[Path]:
    """Plot every saved episode under ``root`` into ``out`` (default ``root/plots``);
    returns the files written (see :func:`plot_runs`)."""
    root = Path(root)
    dirs = eval_dirs(root)
    odir = Path(out) if out else root / "plots"
    what = f"--out {str(odir)!r}" if out else f"{str(odir)!r} (the default --out)"
    return [f.path for f in plot_runs(dirs, root, odir, gif, what)]


def write_figure_index(path: Path, figures: Sequence[Figure], base: Path) -> None:
    """``figures.json`` at ``path``: ``{"version": 1, "figures": [{"file", "kind",
    "network", "scenario", "agents", "controller", "filter", "num_slow", "trial",
    "dynamics", "spawn", "traffic"}, ...]}`` with ``file`` relative to ``base``; ``kind`` is
    ``traj``, ``heatmap``, ``throughput``, ``gif`` or ``throughput_filters`` (which also
    has ``filters``, left to right)."""
    entries = [{"file": os.path.relpath(f.path, base), **f.meta} for f in figures]
    atomic_write_text(
        path, json.dumps({"version": FIGURE_INDEX_VERSION, "figures": entries}, indent=1) + "\n"
    )


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "plot",
        help="trajectory, speed heatmap, throughput, GIF figures",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("dir", metavar="DIR", help="an eval output folder or a folder above several")
    p.add_argument("--out", default=None, metavar="DIR", help="figure folder (default DIR/plots)")
    p.add_argument(
        "--gif",
        choices=("first", "all", "none"),
        default="first",
        help="animated GIFs: of the first saved episode per folder (default), all, none",
    )
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    files = plot_dir(Path(args.dir), Path(args.out) if args.out else None, args.gif)
    for f in files:
        print(f"wrote {f}")
    return 0
