"""Paper metrics (Sec. V-A), computed from the simulator's per-step records.

Definitions, following the paper's text (where the authors' public code differs,
see ``docs/paper-fidelity.md``, we follow the text):

* **C% (conformance)** - "the average percentage of time an aircraft remains within
  the boundary while traversing through the corridor, while in phase 2": per aircraft,
  steps inside the corridor walls / steps in phase 2 (between the gate lines of its
  current corridor), averaged over aircraft that spent time in phase 2.
* **S% (completion rate)** - "the percentage of aircraft that successfully navigate
  the sequence of corridors assigned to them within the length of the episode": share
  of aircraft that reached their final goal after their last corridor.
* **Average speed (knots)** - "the total distance each agent travels along the
  corridor network ... divided by the time taken": per aircraft, distance flown from
  entry to finish (or to the episode's end) / time in the air, averaged over aircraft.
* **I% (need for tactical intervention)** - "the fraction of time an agent requires
  tactical intervention over the total time it takes to traverse": per aircraft,
  steps during which another aircraft is closer than the minimum separation / steps
  in the air, averaged over aircraft. Sampled at the steps (as the paper) and, as an
  extra, exactly between steps.

All functions take arrays over aircraft; percentages are in [0, 100].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layered_atm.units import MPS_TO_KT


def _mean_where(values: np.ndarray, valid: np.ndarray, axis: int = -1) -> np.ndarray:
    cnt = valid.sum(axis)
    tot = np.where(valid, values, 0.0).sum(axis)
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def summarize_counters(
    counters: dict[str, np.ndarray],
    done: np.ndarray,
    spawned: np.ndarray,
    dt_s: float,
    episode_return: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Episode metrics ``(M,)`` from per-aircraft counters ``(M, N)``.

    Counters: ``active_steps``, ``phase2_steps``, ``inside_steps``,
    ``los_sampled_steps``, ``los_exact_steps``, ``distance_m``. Aircraft that never
    entered the airspace count as not completed and are left out of the averages.
    """
    active = counters["active_steps"]
    flown = spawned & (active > 0)
    p2 = counters["phase2_steps"]
    conf = np.where(p2 > 0, 100.0 * counters["inside_steps"] / np.maximum(p2, 1), np.nan)
    speed = (
        np.where(flown, counters["distance_m"] / np.maximum(active * dt_s, 1e-9), np.nan)
        * MPS_TO_KT
    )
    i_s = np.where(flown, 100.0 * counters["los_sampled_steps"] / np.maximum(active, 1), np.nan)
    i_e = np.where(flown, 100.0 * counters["los_exact_steps"] / np.maximum(active, 1), np.nan)
    out = {
        "conformance_pct": _mean_where(conf, p2 > 0),
        "completion_pct": 100.0 * done.mean(-1),
        "avg_speed_kt": _mean_where(speed, flown),
        "intervention_pct": _mean_where(i_s, flown),
        "intervention_exact_pct": _mean_where(i_e, flown),
    }
    if episode_return is not None:
        out["episode_return"] = _mean_where(episode_return, flown)
    return out


@dataclass
class EpisodeRecord:
    """Per-step records of one episode of ``N`` aircraft over ``T`` steps (SI units).

    ``pos (T, N, 2)`` m, ``speed (T, N)`` m/s are after each step; ``active (T, N)``
    marks aircraft in the air during the step; ``phase``, ``inside``, ``leg``,
    ``los_sampled``, ``los_exact`` are per step; ``min_dist_exact_m (T, N)`` the exact
    minimum distance to any other aircraft within the step. Per aircraft:
    ``spawn_step``, ``finish_step`` (-1 if not finished), ``route_id``, ``v_max_mps``,
    ``route_length_m`` (shortest route distance, Table VI), ``spawn_pos`` (N, 2).
    """

    dt_s: float
    pos: np.ndarray
    speed: np.ndarray
    active: np.ndarray
    phase: np.ndarray
    inside: np.ndarray
    leg: np.ndarray
    los_sampled: np.ndarray
    los_exact: np.ndarray
    min_dist_exact_m: np.ndarray
    spawn_step: np.ndarray
    finish_step: np.ndarray
    route_id: np.ndarray
    v_max_mps: np.ndarray
    route_length_m: np.ndarray
    spawn_pos: np.ndarray
    free_flow_time_s: np.ndarray | None = None

    @property
    def num_steps(self) -> int:
        return self.pos.shape[0]

    def distance_m(self) -> np.ndarray:
        """Distance flown per aircraft (m): length of its polyline while active."""
        start = np.concatenate([self.spawn_pos[None], self.pos[:-1]], axis=0)
        step = np.hypot(self.pos[..., 0] - start[..., 0], self.pos[..., 1] - start[..., 1])
        return np.where(self.active, step, 0.0).sum(0)

    def counters(self) -> dict[str, np.ndarray]:
        inphase2 = self.active & (self.phase == 2)
        return {
            "active_steps": self.active.sum(0).astype(float),
            "phase2_steps": inphase2.sum(0).astype(float),
            "inside_steps": (self.active & self.inside).sum(0).astype(float),
            "los_sampled_steps": (self.active & self.los_sampled).sum(0).astype(float),
            "los_exact_steps": (self.active & self.los_exact).sum(0).astype(float),
            "distance_m": self.distance_m(),
        }


def conformance_pct(phase: np.ndarray, inside: np.ndarray, active: np.ndarray) -> float:
    """C%: mean over aircraft of (steps inside the walls / steps in phase 2)."""
    p2 = (active & (phase == 2)).sum(0)
    ins = (active & inside).sum(0)
    valid = p2 > 0
    return float(np.mean(100.0 * ins[valid] / p2[valid])) if valid.any() else float("nan")


def completion_pct(finish_step: np.ndarray) -> float:
    """S%: share of aircraft that reached their final goal within the episode."""
    return float(100.0 * np.mean(finish_step >= 0))


def average_speed_kt(distance_m: np.ndarray, active_steps: np.ndarray, dt_s: float) -> float:
    """Mean over aircraft of distance flown / time in the air, in knots."""
    ok = active_steps > 0
    return (
        float(np.mean(distance_m[ok] / (active_steps[ok] * dt_s)) * MPS_TO_KT)
        if ok.any()
        else float("nan")
    )


def intervention_pct(los: np.ndarray, active: np.ndarray) -> float:
    """I%: mean over aircraft of (steps in loss of separation / steps in the air)."""
    n = active.sum(0)
    ok = n > 0
    k = (active & los).sum(0)
    return float(np.mean(100.0 * k[ok] / n[ok])) if ok.any() else float("nan")


def throughput_per_min(
    exit_times_s: np.ndarray, t_grid_s: np.ndarray, window_s: float = 60.0
) -> np.ndarray:
    """Exits per minute in a sliding window ending at each time of ``t_grid_s``."""
    t = np.sort(np.asarray(exit_times_s, dtype=float))
    hi = np.searchsorted(t, t_grid_s, side="right")
    lo = np.searchsorted(t, t_grid_s - window_s, side="right")
    return (hi - lo) * (60.0 / window_s)


def episode_metrics(rec: EpisodeRecord) -> dict[str, float]:
    """All per-episode metrics of one record (paper metrics plus extras)."""
    c = rec.counters()
    s = summarize_counters(
        {k: v[None] for k, v in c.items()},
        (rec.finish_step >= 0)[None],
        (rec.spawn_step >= 0)[None],
        rec.dt_s,
    )
    out = {k: float(v[0]) for k, v in s.items()}
    md = np.where(rec.active, rec.min_dist_exact_m, np.inf)
    out["min_separation_km"] = float(md.min() / 1000.0) if np.isfinite(md).any() else float("nan")
    return out


def selection_score(C: float, S: float, I: float) -> float:
    """The checkpoint-selection score ``S + C - 10 I`` of mean conformance ``C`` (%),
    completion ``S`` (%) and intervention rate ``I`` (%): one point of I% costs as much
    as ten points of conformance or completion, so a policy that loses separation more
    often ranks lower even when it flies the corridors better."""
    return S + C - 10.0 * I
