"""Paper metrics (Sec. V-A), computed from the simulator's per-step records.

Each metric is defined once, here: the paper's words, then ours. Where the authors'
public code differs from the text, we follow the text (``docs/paper-fidelity.md``).
Percentages are in [0, 100]. An aircraft that never entered the airspace counts as not
completed and is left out of the averages.

**Traversal window.** An aircraft traverses the corridor network from its first crossing
of the first corridor's entry gate line (the start of phase 2 of its first corridor) until
it reaches its final goal or, if it does not, until the episode ends. In steps: from the
step during which it crosses that gate (the first step at whose end the record shows
``phase >= 2`` on leg 0, or a later leg) through its last step in the air. The crossing
is not interpolated (the record carries no geometry), so the window opens up to one step
(``dt``, about 90 m at 175 kt with the default 1 s) before the gate. An aircraft that never
reaches the first gate has no window and is left out of the averages over windows.

* **C% (conformance)** ``conformance_pct`` - paper: "the average percentage of time an
  aircraft remains within the boundary while traversing through the corridor, while in
  phase 2". Ours: per aircraft, steps inside the walls of its current corridor / steps
  in phase 2 (between that corridor's gate lines), averaged over aircraft with phase-2
  steps.
* **S% (completion rate)** ``completion_pct`` - paper: "the percentage of aircraft that
  successfully navigate the sequence of corridors assigned to them within the length of
  the episode". Ours: the share of aircraft that reached their final goal after their
  last corridor.
* **Average speed** ``avg_speed_kt`` (knots) - paper: "the total distance each agent
  travels along the corridor network and dividing it by the time taken". Ours: per
  aircraft, the distance flown in its traversal window / the window's duration, averaged
  over aircraft with a window. Extra ``avg_speed_from_spawn_kt``: the same over the whole
  flight, from the spawn point (about 1 km before the first gate, including the
  acceleration from the spawn speed) to the goal or the episode's end.
* **I% (need for tactical intervention)** ``intervention_pct`` - paper: an intervention
  is flagged "at any timestep when an aircraft is too close to another aircraft and
  violates the minimum separation distance"; I% is "the fraction of time an agent
  requires tactical intervention over the total time it takes to traverse a corridor".
  Ours (a corridor read as the aircraft's sequence of corridors): per aircraft, the steps
  of its traversal window at whose end another aircraft is closer than the minimum
  separation / the steps of the window, averaged over aircraft with a window;
  ``intervention_exact_pct`` the same with the separation checked exactly between steps
  (anywhere within the step). Extras ``intervention_flight_pct`` and
  ``intervention_exact_flight_pct``: the same over the whole flight (spawn to goal or
  episode end).

**Flow metrics** (computed in :mod:`layered_atm.flow_metrics`, which also documents the
record's timing convention):

* **Free-flow time** (the paper's "fastest possible travel times, in the absence of
  congestion") - time to fly the **free-flow path** at ``v_max`` (after accelerating from
  the spawn speed at ``a_max`` if given; turns and separation ignored). The free-flow path
  is the shortest path from the aircraft's spawn point through every gate of its route in
  order (:func:`~layered_atm.network.shortest_path_km`) to within ``goal_threshold_km`` of
  its final goal: ``max(S - r, 0)``, ``S`` the shortest such path to the goal itself and
  ``r`` the goal threshold (exact, since the goal lies more than ``r`` beyond the last
  exit gate).
* **Travel time** - demand time (when the plan had the aircraft enter; its spawn where
  the record does not say) to reaching the final goal, finished aircraft only: a wait
  before the entry point (entry delay, :mod:`layered_atm.flow_metrics`) counts in it.
* **Throughput** (the paper's "exit throughput ... over episode time", "sliding window: 60
  seconds") - exits (aircraft reaching their final goal) per minute in a 60 s sliding
  window ``(t - 60 s, t]``.
* **Throughput reference** (the paper's "theoretical upper bound on the throughput
  computed by assuming all aircraft travel at their maximum allowable speed (175 knots)
  along conflict-free trajectories", sliding window 60 s) - the same curve with
  every aircraft exiting at its spawn time plus its free-flow time at 175 kt from the
  nominal spawn speed. It is not a bound: aircraft spawned later than planned (metering
  waits for a clear approach), or held up and then bunched at a merge, exit closer
  together than their free-flow times would have them, so the actual windowed curve can
  exceed it.
* **Throughput bound** - a bound by construction. Aircraft ``i``, spawned at step ``s_i``
  with speed ``v_i`` (its first step's distance / dt; at least ``v_min``, as the traffic
  draws it), cannot reach its goal before ``e_i = s_i dt + T_i``, where ``T_i`` is the
  least time to fly ``D_i`` accelerating from ``v_i`` at ``a_max`` to its own ``v_max``
  (at ``v_max`` throughout without ``a_max``), and ``D_i`` is its free-flow path if its
  flown polyline (spawn point, then its position after each step in the air) passes
  through every gate of its route in order
  (:func:`~layered_atm.flow_metrics.passes_gates`), else the straight distance to the goal
  less ``r``, ``max(|p_spawn - goal| - r, 0)``; less 1 micrometre for rounding. Proof that
  an aircraft finishing at ``f_i dt`` has ``f_i dt >= e_i``: (a) its polyline from the
  spawn point to its position at the end of step ``f_i - 1`` (within ``r`` of the goal,
  past the last gate) is at least ``D_i`` long: in the first case it is a polyline through
  the gates in order ending within ``r`` of the goal, so at least ``S - r`` (triangle
  inequality); in the second, at least the straight distance. (b) That length is
  ``sum_j v_j dt`` over its ``m = f_i - s_i`` steps (forward Euler moves each step at the
  speed at its start), with ``v_0 = v_i`` and ``v_{j+1} <= min(v_j + a_max dt, v_max)``,
  so ``v_j <= u(j dt)``, ``u(t) = min(v_i + a_max t, v_max)`` (induction); ``u`` is
  non-decreasing, so ``sum_j v_j dt <= integral_0^{m dt} u``, the distance of the fastest
  profile in time ``m dt``. (c) Hence that distance reaches ``D_i`` within ``m dt``, i.e.
  ``m dt >= T_i``. So the cumulative exits by any time ``t``, ``A(t) = #{i finished,
  f_i dt <= t}``, never exceed ``B(t) = #{i spawned, e_i <= t}``, and the exits in any
  window ``(t - W, t]``, ``A(t) - A(t - W)``, never exceed ``B(t) - A(t - W)`` (the
  windowed bound: what could have exited by ``t`` less what had exited before the window).
  Turns, corridor walls and separation are ignored, which only loosens it.
* **Route statistics** (the paper's route table: "Avg. shortest distance", "Avg. actual
  distance", "Avg. speed" per route; "the actual distance traveled is within 8.02% of the
  shortest possible routes (without considering congestion)"; its shortest distances are
  the gate-centre polylines) - ours, per route, over aircraft that finished: the shortest
  distance ``shortest_km`` (first entry gate to last exit gate through every gate,
  :meth:`~layered_atm.network.Network.shortest_route_km`), the gate-centre polyline
  ``centerline_km`` (:meth:`~layered_atm.network.Network.route_length_km`), the actual
  distance flown between the same two gate lines' crossings (interpolated within the
  step) and the average speed over that stretch (actual distance / time between the
  crossings). An aircraft that crosses every gate within the corridor width
  (``through_gates`` counts them) flies at least ``shortest_km`` there; one that cuts
  outside a corridor can fly less.

:func:`episode_metrics` gives the paper metrics of an :class:`EpisodeRecord`;
:func:`~layered_atm.flow_metrics.flow_metrics` and
:func:`~layered_atm.flow_metrics.route_statistics` the flow metrics.
:func:`summarize_counters` is the training monitor
(:meth:`layered_atm.sim.BatchedCorridorSim.episode_statistics`): the simulator's running
counters cover the whole flight, so its ``avg_speed_kt``, ``intervention_pct`` and
``intervention_exact_pct`` are the whole-flight figures (``avg_speed_from_spawn_kt``,
``intervention_flight_pct``, ``intervention_exact_flight_pct``). They serve training
curves and checkpoint selection; evaluations report :func:`episode_metrics`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layered_atm.corridor_frame import IN
from layered_atm.units import MPS_TO_KT


def _mean_where(values: np.ndarray, valid: np.ndarray, axis: int = -1) -> np.ndarray:
    cnt = valid.sum(axis)
    tot = np.where(valid, values, 0.0).sum(axis)
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def conformance_pct(inside_steps: np.ndarray, phase2_steps: np.ndarray) -> np.ndarray:
    """C% over the last axis (aircraft): mean of ``100 inside_steps / phase2_steps`` over
    aircraft with phase-2 steps; NaN where there are none."""
    valid = phase2_steps > 0
    return _mean_where(100.0 * inside_steps / np.maximum(phase2_steps, 1), valid)


def completion_pct(done: np.ndarray) -> np.ndarray:
    """S% over the last axis (aircraft): the share of aircraft that reached their goal."""
    return 100.0 * np.asarray(done, dtype=float).mean(-1)


def average_speed_kt(distance_m: np.ndarray, steps: np.ndarray, dt_s: float) -> np.ndarray:
    """Mean over the last axis (aircraft) of ``distance_m`` (m) flown in a window of
    ``steps`` steps of ``dt_s`` (s), in knots, over aircraft with a non-empty window."""
    valid = steps > 0
    return _mean_where(distance_m / np.maximum(steps * dt_s, 1e-9) * MPS_TO_KT, valid)


def intervention_pct(los_steps: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Mean over the last axis (aircraft) of ``100 los_steps / steps``: the share of a
    window's steps in loss of separation, over aircraft with a non-empty window."""
    valid = steps > 0
    return _mean_where(100.0 * los_steps / np.maximum(steps, 1), valid)


def summarize_counters(
    counters: dict[str, np.ndarray],
    done: np.ndarray,
    spawned: np.ndarray,
    dt_s: float,
    episode_return: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Training-monitor metrics ``(M,)`` of ``M`` episodes from per-aircraft whole-flight
    counters ``(M, N)`` (module docstring): ``active_steps``, ``phase2_steps``,
    ``inside_steps``, ``los_sampled_steps``, ``los_exact_steps``, ``distance_m``."""
    active = counters["active_steps"]
    out = {
        "conformance_pct": conformance_pct(counters["inside_steps"], counters["phase2_steps"]),
        "completion_pct": completion_pct(done),
        "avg_speed_kt": average_speed_kt(counters["distance_m"], active, dt_s),
        "intervention_pct": intervention_pct(counters["los_sampled_steps"], active),
        "intervention_exact_pct": intervention_pct(counters["los_exact_steps"], active),
    }
    if episode_return is not None:
        out["episode_return"] = _mean_where(episode_return, spawned & (active > 0))
    return out


@dataclass
class EpisodeRecord:
    """Per-step records of one episode of ``N`` aircraft over ``T`` steps (SI units).

    Record index ``k`` is the step from ``t = k dt`` to ``(k + 1) dt``. ``pos (T, N, 2)`` m,
    ``speed (T, N)`` m/s are after each step; ``active (T, N)`` marks aircraft in the air
    during the step; ``phase``, ``inside``, ``leg``, ``los_sampled``, ``los_exact`` are per
    step (phase and leg at its end); ``min_dist_exact_m (T, N)`` the exact minimum
    distance to any other aircraft within the step. Per aircraft: ``spawn_step`` (it
    enters at ``spawn_step dt`` at ``spawn_pos (N, 2)`` and is active from that step),
    ``finish_step`` (it reached its goal at ``finish_step dt``, during the step before;
    -1 if not finished), ``route_id``, ``v_max_mps``, ``route_length_m`` (the gate-centre
    length of its route, :meth:`~layered_atm.network.Network.route_length_km`);
    ``noncooperative (N,)`` (bool, or None: none) marks aircraft that ignored the stack
    (:mod:`layered_atm.noncooperative`); ``demand_time_s (N,)`` (s, or None: not
    recorded) when the plan had each aircraft enter (its demand; the flow layer,
    :mod:`layered_atm.flow`, may release it later).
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
    demand_time_s: np.ndarray | None = None
    noncooperative: np.ndarray | None = None

    @property
    def cooperative(self) -> np.ndarray:
        """``(N,)`` aircraft that flew the stack's commands."""
        if self.noncooperative is None:
            return np.ones(self.pos.shape[1], dtype=bool)
        return ~np.asarray(self.noncooperative, dtype=bool)

    @property
    def num_steps(self) -> int:
        return self.pos.shape[0]

    def step_start_positions(self) -> np.ndarray:
        """Position (m) of each aircraft at the start of each step ``(T, N, 2)``."""
        start = np.concatenate([self.spawn_pos[None], self.pos[:-1]], axis=0)
        at_spawn = np.arange(self.num_steps)[:, None] == self.spawn_step[None, :]
        return np.where(at_spawn[..., None], self.spawn_pos[None], start)

    def step_distance_m(self) -> np.ndarray:
        """Distance (m) flown in each step ``(T, N)``; 0 where not active."""
        d = self.pos - self.step_start_positions()
        return np.where(self.active, np.hypot(d[..., 0], d[..., 1]), 0.0)

    def distance_m(self) -> np.ndarray:
        """Distance flown per aircraft (m): length of its polyline while active."""
        return self.step_distance_m().sum(0)

    def traversal_window(self) -> np.ndarray:
        """``(T, N)``: the steps of each aircraft's traversal window (module docstring)."""
        reached = self.active & ((self.leg > 0) | (self.phase >= IN))
        first = np.where(reached.any(0), reached.argmax(0), self.num_steps)
        return self.active & (np.arange(self.num_steps)[:, None] >= first[None, :])

    def counters(self) -> dict[str, np.ndarray]:
        """Per-aircraft sums: the whole-flight counters of :func:`summarize_counters` and
        those of the traversal window (``traversal_steps``, ``traversal_distance_m``,
        ``los_sampled_traversal_steps``, ``los_exact_traversal_steps``)."""
        window = self.traversal_window()
        step = self.step_distance_m()
        return {
            "active_steps": self.active.sum(0).astype(float),
            "phase2_steps": (self.active & (self.phase == IN)).sum(0).astype(float),
            "inside_steps": (self.active & self.inside).sum(0).astype(float),
            "los_sampled_steps": (self.active & self.los_sampled).sum(0).astype(float),
            "los_exact_steps": (self.active & self.los_exact).sum(0).astype(float),
            "distance_m": step.sum(0),
            "traversal_steps": window.sum(0).astype(float),
            "traversal_distance_m": np.where(window, step, 0.0).sum(0),
            "los_sampled_traversal_steps": (window & self.los_sampled).sum(0).astype(float),
            "los_exact_traversal_steps": (window & self.los_exact).sum(0).astype(float),
        }


def throughput_per_min(
    exit_times_s: np.ndarray, t_grid_s: np.ndarray, window_s: float = 60.0
) -> np.ndarray:
    """Exits per minute in a sliding window ``(t - window_s, t]`` ending at each time of
    ``t_grid_s``."""
    t = np.sort(np.asarray(exit_times_s, dtype=float))
    hi = np.searchsorted(t, t_grid_s, side="right")
    lo = np.searchsorted(t, t_grid_s - window_s, side="right")
    return (hi - lo) * (60.0 / window_s)


def episode_metrics(rec: EpisodeRecord) -> dict[str, float]:
    """All per-episode metrics of one record (module docstring), plus
    ``min_separation_km``, the least exact distance (km) between two aircraft in the air.
    The averages are over the cooperative aircraft (:attr:`EpisodeRecord.cooperative`:
    all, unless some were non-cooperative); their I% counts a loss of separation with
    any aircraft."""
    coop = rec.cooperative
    c = {k: v[coop] for k, v in rec.counters().items()}
    win, act, dt = c["traversal_steps"], c["active_steps"], rec.dt_s
    out = {
        "conformance_pct": conformance_pct(c["inside_steps"], c["phase2_steps"]),
        "completion_pct": completion_pct(rec.finish_step[coop] >= 0),
        "avg_speed_kt": average_speed_kt(c["traversal_distance_m"], win, dt),
        "intervention_pct": intervention_pct(c["los_sampled_traversal_steps"], win),
        "intervention_exact_pct": intervention_pct(c["los_exact_traversal_steps"], win),
        "avg_speed_from_spawn_kt": average_speed_kt(c["distance_m"], act, dt),
        "intervention_flight_pct": intervention_pct(c["los_sampled_steps"], act),
        "intervention_exact_flight_pct": intervention_pct(c["los_exact_steps"], act),
    }
    result = {k: float(v) for k, v in out.items()}
    md = np.where(rec.active, rec.min_dist_exact_m, np.inf)
    result["min_separation_km"] = (
        float(md.min() / 1000.0) if np.isfinite(md).any() else float("nan")
    )
    return result


def selection_score(C: float, S: float, I: float) -> float:
    """The checkpoint-selection score ``S + C - 10 I`` of mean conformance ``C`` (%),
    completion ``S`` (%) and intervention rate ``I`` (%): one point of I% costs as much
    as ten points of conformance or completion, so a policy that loses separation more
    often ranks lower even when it flies the corridors better."""
    return S + C - 10.0 * I
