"""Rule-based reference controller: the non-learned baseline every result is read against.

Per aircraft, from its own state, its current corridor, the goal it observes (the next
corridor's entry gate, or the final goal) and its observed neighbours:

**Steering (pure pursuit on the corridor axis).** With ``s`` the aircraft's progress
along the axis and lookahead ``L_a``, the pursuit point is ``entry + min(s + L_a, L) u``;
past the exit it continues from the exit gate toward the goal. The turn-rate command
is ``omega = clip(k_psi * wrap(psi_target - theta), +-omega_max)``.

**Speed before turns.** Leaving corridor ``k`` toward the next entry gate ``g`` at
bearing ``Delta`` off the axis, a circular arc through ``g`` turns by ``2 Delta``.
Starting the turn ``x`` before the exit, the arc's chord is ``|g - exit| + 2x`` and
its lateral deviation at the gate ``x^2 / 2R``. Allowing ``c w / 2`` of the width,
``c = corner_cut cos(2 Delta)`` (less for sharper turns), gives ``x = sqrt(c w R)`` and
``2 R sin Delta = |g - exit| + 2 sqrt(c w R)``, a quadratic in ``sqrt(R)``. Flying the
arc needs ``v <= omega_max R`` (the ``paper`` profile's 0.075 rad/s makes this bind at
junctions). With ``D`` metres to the exit gate, the aircraft keeps
``v <= sqrt(v_turn^2 + 2 eta |a_min| D)`` so that it can still brake in time. Before
the entry gate, the same bound applies to the turn onto the axis. On the last leg the
goal is a point with no heading: no bound at the exit. Past the exit, with the goal
``d`` away at bearing ``alpha`` off the heading, a full-rate turn of radius ``R`` (centre
``C`` abeam on the goal's side) has ``|C - G|^2 = d^2 + R^2 - 2 d R sin alpha``; it
circles the goal without coming within ``r_g`` = ``goal_capture_m`` of it where ``|C - G|
< R - r_g``. So where ``d sin alpha > r_g`` the aircraft keeps ``v <= turn_margin
omega_max R_g``, ``R_g = (d^2 - r_g^2) / (2 (d sin alpha - r_g))`` (``alpha`` taken at
most pi / 2): one that leaves its last corridor off the axis slows until it can turn
onto the goal instead of orbiting it (at 90 m/s the ``paper`` turn radius is 1.2 km).

**Car following and merging (gap law).** A neighbour flying in the same direction
(headings within ``acos(merge_cos)``) within ``ahead_half_width_m`` of the bisector of the
two headings is in trail: it leads when it is ahead along that bisector, at the gap
``g`` measured along it. Of any such pair one leads the other (unless exactly abreast),
whatever the two headings (a test in one aircraft's own frame lets two converging
aircraft abreast each count the other as ahead, and both brake). Any other neighbour
that heads to our goal point and is closer to it leads as a merging stream, at ``g`` =
the difference of the two distances to the goal. With the nearest leader's gap ``g``
and speed ``v_l``, and ``g_0`` = ``gap_min_m``, ``T_h`` = ``time_headway_s``:
``v <= min(v_l + k_g (g - g_0 - T_h v), v_m + sqrt((v_l - v_m)^2 + 2 b max(g - g_0, 0)))``
with ``v_m = v_min``, ``b = eta_f |a_min|`` (``eta_f`` = ``follow_brake_margin``, 1: full
braking): a proportional law on the desired gap, and (unless ``follow_braking_bound`` is
off) the braking bound of safe-distance car following. A leader braking at ``b`` from
``v_l`` to ``v_m`` and a follower braking at ``b`` from ``v`` to ``v_m`` close the gap by
``(v - v_l)(v + v_l - 2 v_m) / 2b`` (the leader holds ``v_m`` while the follower still
brakes); the bound keeps that within ``g - g_0``, so a follower closing on a leader that
brakes hard starts braking early enough, and one behind a leader already at ``v_m``
closes only ``(v - v_m)^2 / 2b``.
Acceleration ``a = clip(k_v (v_des - v))``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layered_atm.config import DynamicsConfig
from layered_atm.observations import V_REF_MPS, Observation
from layered_atm.steering import PursuitParams, pursuit_turn_rate, wrap


@dataclass(frozen=True)
class RuleParams:
    """Gains and distances of the rule-based controller (SI unless named)."""

    lookahead_m: float = 250.0
    lookahead_radius_frac: float = 0.6
    corner_cut: float = 0.05
    k_heading: float = 1.5
    k_speed: float = 0.5
    brake_margin: float = 0.7
    follow_brake_margin: float = 1.0
    follow_braking_bound: bool = True
    turn_margin: float = 0.85
    gap_min_m: float = 350.0
    time_headway_s: float = 2.0
    goal_capture_m: float = 300.0
    k_gap: float = 0.05
    merge_cos: float = 0.5
    ahead_half_width_m: float = 250.0


class RuleBasedController:
    """Pure pursuit + turn-aware speed law + gap law (see module docstring)."""

    def __init__(self, dynamics: DynamicsConfig | None = None, params: RuleParams | None = None):
        self.dyn = dynamics or DynamicsConfig()
        self.p = params or RuleParams()

    def act(self, obs: Observation) -> np.ndarray:
        p, dyn = self.p, self.dyn
        st = obs.state
        x, y, th, v = st[..., 0], st[..., 1], st[..., 2], st[..., 3]
        e, u = obs.corridor_entry, obs.corridor_axis
        L = obs.corridor_length
        rx, ry = x - e[..., 0], y - e[..., 1]
        s = rx * u[..., 0] + ry * u[..., 1]
        exit_x, exit_y = e[..., 0] + L * u[..., 0], e[..., 1] + L * u[..., 1]
        gx, gy = obs.goal[..., 0], obs.goal[..., 1]
        to_goal = np.hypot(gx - exit_x, gy - exit_y)
        gdir_x = (gx - exit_x) / np.maximum(to_goal, 1e-6)
        gdir_y = (gy - exit_y) / np.maximum(to_goal, 1e-6)

        omega = pursuit_turn_rate(
            st,
            e,
            u,
            L,
            obs.goal,
            dyn.omega_max_radps,
            PursuitParams(p.lookahead_m, p.lookahead_radius_frac, p.k_heading),
        )

        # speed before the turn after the exit gate (not on the last leg: the goal is a point)
        axis_ang = np.arctan2(u[..., 1], u[..., 0])
        delta = np.abs(wrap(np.arctan2(gdir_y, gdir_x) - axis_ang))
        sin_d = np.maximum(np.sin(np.minimum(delta, np.pi / 2)), 1e-6)
        wc = p.corner_cut * np.maximum(np.cos(2.0 * delta), 0.0) * obs.corridor_width
        q = (2.0 * np.sqrt(wc) + np.sqrt(4.0 * wc + 8.0 * sin_d * to_goal)) / (4.0 * sin_d)
        radius = q * q
        v_turn = np.where(obs.last_leg, np.inf, p.turn_margin * dyn.omega_max_radps * radius)
        brake = 2.0 * p.brake_margin * abs(dyn.a_min_mps2)
        d_exit = np.maximum(L - s, 0.0)
        v_des = np.sqrt(np.minimum(v_turn, 1e6) ** 2 + brake * d_exit)
        # before the entry gate: the turn onto the axis
        head_err = np.abs(wrap(th - axis_ang))
        d_gate = np.hypot(rx, ry)
        need = np.maximum(d_gate, 1.0) / np.maximum(
            2.0 * np.sin(np.minimum(head_err, np.pi / 2) / 2), 1e-3
        )
        v_entry = p.turn_margin * dyn.omega_max_radps * need
        v_des = np.where(s < 0.0, np.minimum(v_des, v_entry), v_des)
        # past the last exit: the turn onto the goal point
        d_goal = np.hypot(gx - x, gy - y)
        off = d_goal * np.sin(np.minimum(np.abs(wrap(np.arctan2(gy - y, gx - x) - th)), np.pi / 2))
        r_g = p.goal_capture_m
        radius_goal = (d_goal**2 - r_g**2) / np.maximum(2.0 * (off - r_g), 1e-9)
        v_goal = np.where(off > r_g, p.turn_margin * dyn.omega_max_radps * radius_goal, np.inf)
        v_des = np.where(obs.last_leg & (s > L), np.minimum(v_des, v_goal), v_des)

        # gap law on leaders (same direction ahead, or closer to our goal and heading there)
        v_des = np.minimum(v_des, self._gap_speed(obs, v))
        v_des = np.clip(v_des, dyn.v_min_mps, obs.v_max_mps)
        acc = np.clip(p.k_speed * (v_des - v), dyn.a_min_mps2, dyn.a_max_mps2)
        cmd = np.stack([omega, acc], axis=-1)
        return np.where(obs.active[..., None], cmd, 0.0)

    def _gap_speed(self, obs: Observation, v: np.ndarray) -> np.ndarray:
        p = self.p
        nb = obs.neighbors.astype(np.float64)
        mask = obs.neighbor_mask
        rvx = nb[..., 2] * V_REF_MPS  # relative velocity along our heading
        rvy = nb[..., 3] * V_REF_MPS
        v_lead_along = v[..., None] + rvx  # leader's speed component along our heading
        same_dir = v_lead_along > p.merge_cos * np.hypot(v_lead_along, rvy)

        st = obs.state
        E, N, K = mask.shape
        idx = obs.neighbor_index
        flat = (idx + (np.arange(E) * N)[:, None, None]).ravel()
        others = st if obs.sensed is None else obs.sensed.others  # as sensed, off-nominal
        nst = np.take(others.reshape(-1, 4), flat, axis=0).reshape(E, N, K, 4)
        # in trail: ahead along the bisector of the two headings (one of any pair leads)
        th = st[..., 2:3]
        bx, by = np.cos(th) + np.cos(nst[..., 2]), np.sin(th) + np.sin(nst[..., 2])
        bn = np.maximum(np.hypot(bx, by), 1e-9)
        dx, dy = nst[..., 0] - st[..., 0:1], nst[..., 1] - st[..., 1:2]
        along = (dx * bx + dy * by) / bn
        lateral = np.abs(dy * bx - dx * by) / bn
        in_trail = mask & same_dir & (lateral < p.ahead_half_width_m)
        ahead = in_trail & (along > 0.0)
        gap = np.where(ahead, along, np.inf)

        # merging: neighbours closer to our goal point and flying toward it
        gx, gy = obs.goal[..., 0:1], obs.goal[..., 1:2]
        d_self = np.hypot(gx[..., 0] - st[..., 0], gy[..., 0] - st[..., 1])
        dgx, dgy = gx - nst[..., 0], gy - nst[..., 1]
        d_nb = np.hypot(dgx, dgy)
        heads_there = (np.cos(nst[..., 2]) * dgx + np.sin(nst[..., 2]) * dgy) > p.merge_cos * d_nb
        merging = mask & ~in_trail & heads_there & (d_nb < d_self[..., None])
        merging &= along > -p.gap_min_m
        gap = np.minimum(gap, np.where(merging, d_self[..., None] - d_nb, np.inf))
        v_lead = np.where(merging, nst[..., 3], v_lead_along)
        g_des = p.gap_min_m + p.time_headway_s * v[..., None]
        v_cap = v_lead + p.k_gap * (gap - g_des) * 10.0
        if p.follow_braking_bound:
            brake = 2.0 * p.follow_brake_margin * abs(self.dyn.a_min_mps2)
            spare = np.maximum(np.where(np.isfinite(gap), gap, 0.0) - p.gap_min_m, 0.0)
            v_floor = self.dyn.v_min_mps
            v_stop = v_floor + np.sqrt(np.maximum(v_lead - v_floor, 0.0) ** 2 + brake * spare)
            v_cap = np.minimum(v_cap, v_stop)
        v_gap = np.where(np.isfinite(gap), v_cap, np.inf)
        return v_gap.min(-1)
