"""Each loss of separation of saved episodes, explained.

For every pair of aircraft that came closer than the separation (0.15 km, exact in-step
distance) in an episode file of an ``eval`` run folder (``episodes/*.npz``, written for
the first ``--save-episodes`` trials of each aircraft count), with at least one
cooperative aircraft ``c`` (by default the pairs of a cooperative and a non-cooperative
aircraft ``n``; ``--pairs all``: every pair, ``c`` the lower index among the
cooperative), the case is described from the record alone (true states, calm air):

* the first step in loss of separation t_L and the conflict's onset t_0: the first step
  of the unbroken run of steps up to t_L in which the two aircraft's closest approach in
  straight flight over the next ``HORIZON_S`` (20 s) was below the separation; the
  warning t_L - t_0;
* the geometry at t_0, from the heading difference d = wrap(theta_n - theta_c) and the
  position of ``n`` along ``c``'s heading: ``head-on`` (|d| > 150 deg), ``from behind``
  (|d| < 30 deg, ``n`` behind), ``ahead`` (|d| < 30 deg, ``n`` ahead), else ``crossing``
  (merges and junctions); the closing speed -r . w / |r| (m/s) and ``c``'s speed;
* what a lone manoeuvre of ``c`` from t_0 could have kept, against ``n``'s recorded path
  (``n`` as flown; the other traffic and the corridors ignored), the least distance
  over t_0 .. t_L + ``AFTER_S`` (30 s), sampled 10 times per step: ``speed``: ``c``'s own
  recorded path flown with the constant acceleration a_min or a_max from t_0 (speed held
  in [v_min, v_max]; the better of the two); ``turn``: a full-rate turn, left or right,
  with a_min, 0 or a_max (the best of the six; Euler steps as the simulator's). Verdict:
  ``speed`` if braking or accelerating along its path keeps the separation, else
  ``turn`` if a turn off its path does, else ``none`` (no such manoeuvre from the onset
  keeps it: unavoidable within the limits for this aircraft alone, short of a
  manoeuvre sequence these constant ones miss).

    python -m experiments.conflict_cases RUN [RUN ...] [--pairs noncoop|all] [--out F.md]

prints one row per case and the count of each verdict. A case the verdict calls
avoidable alone may still have been forced by the other traffic (a stream ahead
braking, a corridor wall); ``none`` is a lower bound on what no controller of ``c`` could
have done.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from experiments.trials import atomic_write_text, load_episode
from layered_atm.config import SEPARATION_KM, DynamicsConfig
from layered_atm.dynamics import wrap_angle
from layered_atm.flow_metrics import pair_min_distance_m
from layered_atm.metrics import EpisodeRecord
from layered_atm.validation import ConfigError

HORIZON_S = 20.0
"""Look-ahead of the straight-flight closest approach that defines the onset (s)."""
AFTER_S = 30.0
"""How long after t_L a manoeuvre's least distance is taken (s)."""
SAMPLES = 10
"""Samples per step of the least distance."""
SEPARATION_M = SEPARATION_KM * 1000.0
PAIRS = ("noncoop", "all")


def kinematics(rec: EpisodeRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start positions ``(T, N, 2)`` (m), ground tracks and speeds ``(T, N)`` (rad, m/s)
    of each step, from the displacement over it (each step is a straight segment)."""
    start = rec.step_start_positions()
    disp = rec.pos - start
    speed = np.hypot(disp[..., 0], disp[..., 1]) / rec.dt_s
    return start, np.arctan2(disp[..., 1], disp[..., 0]), speed


def closest_approach_m(rel: np.ndarray, w: np.ndarray, horizon_s: float) -> np.ndarray:
    """Least distance (m) over ``[0, horizon_s]`` of relative position ``rel (..., 2)``
    moving at ``w (..., 2)`` (m/s)."""
    w2 = (w * w).sum(-1)
    tau = np.clip(-(rel * w).sum(-1) / np.maximum(w2, 1e-12), 0.0, horizon_s)
    m = rel + tau[..., None] * w
    return np.hypot(m[..., 0], m[..., 1])


def _least_distance(path_c: np.ndarray, path_n: np.ndarray) -> float:
    """Least distance (m) of two paths ``(K + 1, 2)`` sampled at the same step ends,
    each step linear, at ``SAMPLES`` points per step."""
    f = np.linspace(0.0, 1.0, SAMPLES + 1)[:, None, None]
    a = path_c[:-1][None] + f * (path_c[1:] - path_c[:-1])[None]
    b = path_n[:-1][None] + f * (path_n[1:] - path_n[:-1])[None]
    d = a - b
    return float(np.hypot(d[..., 0], d[..., 1]).min())


def along_path(path: np.ndarray, v0: float, accel: float, steps: int, dt: float,
               dyn: DynamicsConfig, v_max: float) -> np.ndarray:  # fmt: skip
    """The positions ``(steps + 1, 2)`` of an aircraft flying the polyline ``path (K +
    1, 2)`` from its start with speed v0 + accel t held in [v_min, v_max] (m/s) at the
    start of each step (Euler), straight on past its end."""
    seg = np.diff(path, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate(([0.0], np.cumsum(length)))
    s = np.zeros(steps + 1)
    v = v0
    for k in range(steps):
        s[k + 1] = s[k] + dt * v
        v = min(max(v + dt * accel, dyn.v_min_mps), v_max)
    last = seg[-1] / max(length[-1], 1e-9) if len(seg) else np.array([1.0, 0.0])
    inside = np.clip(s, 0.0, cum[-1])
    out = np.column_stack((np.interp(inside, cum, path[:, 0]), np.interp(inside, cum, path[:, 1])))
    beyond = np.maximum(s - cum[-1], 0.0)
    return out + beyond[:, None] * last[None]


def turning(p0: np.ndarray, theta: float, v0: float, omega: float, accel: float,
            steps: int, dt: float, dyn: DynamicsConfig, v_max: float) -> np.ndarray:  # fmt: skip
    """Positions ``(steps + 1, 2)`` under the constant command (omega, accel), Euler as
    the simulator steps (position with the step's heading and speed, then both change)."""
    out = np.empty((steps + 1, 2))
    out[0] = p0
    th, v = theta, v0
    for k in range(steps):
        out[k + 1] = out[k] + dt * v * np.array([math.cos(th), math.sin(th)])
        th += dt * omega
        v = min(max(v + dt * accel, dyn.v_min_mps), v_max)
    return out


def geometry(d_heading: float, along_m: float) -> str:
    """The class of the encounter (module docstring) from the heading difference (rad)
    and ``n``'s position along ``c``'s heading (m)."""
    a = abs(math.degrees(d_heading))
    if a > 150.0:
        return "head-on"
    if a < 30.0:
        return "from behind" if along_m < 0.0 else "ahead"
    return "crossing"


def cases(rec: EpisodeRecord, dyn: DynamicsConfig, pairs: str = "noncoop") -> list[dict[str, Any]]:
    """The cases of one episode (module docstring), in order of t_L."""
    if pairs not in PAIRS:
        raise ConfigError(f"pairs={pairs!r} must be one of {list(PAIRS)}")
    dist, pi, pj = pair_min_distance_m(rec)
    coop = rec.cooperative
    start, theta, speed = kinematics(rec)
    T, dt = rec.pos.shape[0], rec.dt_s
    out = []
    for q in np.flatnonzero((dist < SEPARATION_M).any(axis=0)):
        i, j = int(pi[q]), int(pj[q])
        if pairs == "noncoop" and coop[i] == coop[j]:
            continue
        if not (coop[i] or coop[j]):
            continue
        c, n = (i, j) if coop[i] else (j, i)
        t_l = int(np.flatnonzero(dist[:, q] < SEPARATION_M)[0])
        vel_c = speed[:, c, None] * np.stack((np.cos(theta[:, c]), np.sin(theta[:, c])), -1)
        vel_n = speed[:, n, None] * np.stack((np.cos(theta[:, n]), np.sin(theta[:, n])), -1)
        miss = closest_approach_m(start[:, n] - start[:, c], vel_n - vel_c, HORIZON_S)
        both = rec.active[:, c] & rec.active[:, n]
        t0 = t_l
        while t0 > 0 and both[t0 - 1] and miss[t0 - 1] < SEPARATION_M:
            t0 -= 1
        rel = start[t0, n] - start[t0, c]
        w = vel_n[t0] - vel_c[t0]
        d_head = float(wrap_angle(np.array(theta[t0, n] - theta[t0, c])))
        along = float(rel @ np.array([math.cos(theta[t0, c]), math.sin(theta[t0, c])]))
        t_end = min(T, t_l + int(round(AFTER_S / dt)))
        while t_end > t_l + 1 and not rec.active[t_end - 1, n]:  # n as long as it flies
            t_end -= 1
        steps = t_end - t0
        path_n = np.concatenate((start[t0:t_end, n], rec.pos[t_end - 1 : t_end, n]))
        act = np.flatnonzero(rec.active[t0:, c]) + t0
        flown = np.concatenate((start[act, c], rec.pos[act[-1] : act[-1] + 1, c]))
        v_top = float(rec.v_max_mps[c])
        speed_best = max(
            _least_distance(along_path(flown, speed[t0, c], a, steps, dt, dyn, v_top), path_n)
            for a in (dyn.a_min_mps2, dyn.a_max_mps2)
        )
        turn_best = max(
            _least_distance(
                turning(
                    start[t0, c],
                    theta[t0, c],
                    speed[t0, c],
                    s * dyn.omega_max_radps,
                    a,
                    steps,
                    dt,
                    dyn,
                    v_top,
                ),  # fmt: skip
                path_n,
            )
            for s in (-1.0, 1.0)
            for a in (dyn.a_min_mps2, 0.0, dyn.a_max_mps2)
        )
        verdict = "none"
        if speed_best >= SEPARATION_M:
            verdict = "speed"
        elif turn_best >= SEPARATION_M:
            verdict = "turn"
        out.append(
            {
                "cooperative": c,
                "other": n,
                "t_los_s": t_l * dt,
                "warning_s": (t_l - t0) * dt,
                "geometry": geometry(d_head, along),
                "closing_mps": float(-(rel @ w) / max(np.hypot(*rel), 1e-9)),
                "speed_mps": float(speed[t0, c]),
                "min_sep_km": float(dist[:, q].min()) / 1000.0,
                "speed_alone_km": speed_best / 1000.0,
                "turn_alone_km": turn_best / 1000.0,
                "verdict": verdict,
            }
        )
    return sorted(out, key=lambda r: r["t_los_s"])


def run_cases(runs: list[str], pairs: str = "noncoop") -> list[dict[str, Any]]:
    """The cases of every saved episode of the run folders ``runs``."""
    rows = []
    for run in runs:
        files = sorted((Path(run) / "episodes").glob("*.npz"))
        if not files:
            raise ConfigError(
                f"{run}: no saved episodes (episodes/*.npz); run eval with --save-episodes"
            )
        for f in files:
            rec, spec = load_episode(f)
            dyn = DynamicsConfig.from_profile(spec.get("dynamics", "paper"))
            for row in cases(rec, dyn, pairs):
                rows.append({"run": str(run), "episode": f.stem, **row})
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    """One row per case and the count of each verdict."""
    lines = [
        "| run | episode | aircraft | t_L s | warning s | geometry | closing m/s | speed m/s "
        "| min sep km | speed alone km | turn alone km | verdict |",
        "|---" * 12 + "|",
    ]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['episode']} | {r['cooperative']} / {r['other']} | "
            f"{r['t_los_s']:.0f} | {r['warning_s']:.0f} | {r['geometry']} | "
            f"{r['closing_mps']:.1f} | {r['speed_mps']:.1f} | {r['min_sep_km']:.3f} | "
            f"{r['speed_alone_km']:.3f} | {r['turn_alone_km']:.3f} | {r['verdict']} |"
        )
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("speed", "turn", "none")}
    lines.append("")
    lines.append(
        f"{len(rows)} cases: {counts['speed']} avoidable alone by speed along the path, "
        f"{counts['turn']} only by turning off it, {counts['none']} by neither"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.conflict_cases", description=__doc__.splitlines()[0]
    )
    ap.add_argument("runs", nargs="+", metavar="RUN", help="eval run folders")
    ap.add_argument(
        "--pairs",
        choices=PAIRS,
        default="noncoop",
        help="noncoop: cooperative / non-cooperative pairs (default); all: every pair",
    )
    ap.add_argument("--out", default=None, help="also write the table here (Markdown)")
    args = ap.parse_args(argv)
    try:
        rows = run_cases(args.runs, args.pairs)
    except ConfigError as exc:
        print(f"conflict_cases: error: {exc}", file=sys.stderr)
        return 2
    text = markdown(rows)
    print(text)
    if args.out:
        atomic_write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
