"""Modified voltage potential (MVP) conflict resolution: the field's classic baseline.

The conflict-resolution method of the open BlueSky simulator (Hoekstra's modified voltage
potential), as a memoryless filter with the interface of :class:`safety.CBFFilter`: the
same sensing (neighbours within ``sensing_range_km``, their states only), the same
actuator and speed limits, and a stated look-ahead ``lookahead_s``.

Conflicts. For aircraft i and each neighbour j in range, with relative position
r = p_j - p_i, relative velocity w = V_j - V_i (V = v (cos theta, sin theta)) and the
resolution zone S = ``margin_factor`` x separation::

    t_cpa = -r . w / max(|w|^2, eps)              time to the closest point of approach
    m     = r + t_cpa w                           miss vector at the CPA (j relative to i)
    t_in, t_out = t_cpa -+ sqrt(S^2 - |m|^2) / sqrt(max(|w|^2, eps))
    conflict:  |m| < S  and  t_in <= T  and  t_out >= 0          (T = lookahead_s)

(BlueSky's state-based detection, eps = 1e-6 m^2/s^2; a pair already closer than S counts
until it has left the zone.) Detection uses the resolution zone S, not the separation:
BlueSky keeps each resolution until the pair has passed its CPA, a memoryless filter
re-detects every step, and detecting with S keeps a resolved pair (|m| = S) resolved
instead of letting the nominal command fly it back to the separation.

Resolution of one conflict pair. Head-on (|m| <= ``head_on_m``): the miss vector is
replaced by m = head_on_m (-r_y, r_x) / |r|, so that both aircraft pass each other on the
right (the rules of the air, and the CBF filter's tie-break; BlueSky's code picks the
other side). The CPA is pushed out to S along m; outside the zone (S < |r|, |m| < |r|)
BlueSky's correction e = cos(asin(S / |r|) - asin(|m| / |r|)) accounts for the turn of
the line of sight::

    D     = S / e - |m|     if S < |r| and |m| < |r|,    else  S - |m|
    dv_ij = -share * D * m / (|m| tau),     tau = max(|t_cpa|, dt)

``share`` = ``responsibility`` (1/2: each aircraft of the pair takes half; BlueSky's
horizontal MVP lets each take the whole, share = 1); tau is BlueSky's |t_cpa|, kept at
least one step (a velocity change acts from the next step on).

Command. The resolutions of all conflicts of aircraft i are summed, dV_i = sum_j dv_ij,
and the target velocity V* = V_i + dV_i is flown with the aircraft's limits::

    omega = clip(wrap(atan2(V*) - theta_i) / dt, -omega_max, omega_max)
    a     = clip((|V*| - v_i) / dt, lo_a, hi_a)

with lo_a, hi_a the acceleration box of :func:`safety.cbf_filter.input_box` (actuator
limits and v_min <= v + dt a <= v_max_i). An aircraft without a conflict keeps its
nominal command unchanged. The filter does not see the corridors (``corridor`` is
accepted and ignored).

Info record (the keys of :meth:`safety.CBFFilter.filter_world`). ``status``:
``STATUS_NOMINAL`` (no conflict), ``STATUS_SOLVED`` (resolution flown),
``STATUS_INACTIVE``; ``infeasible``: the target speed |V*| lies outside [v_min, v_max_i]
(the summed resolution asks for a speed the aircraft cannot fly; it flies the nearest);
``active_constraints``: the aircraft's conflicts; ``rows``: its neighbours in range;
``h_min``: the lowest closest-approach barrier value over them, |r + clip(t_cpa, 0, T) w|^2
/ S^2 - 1; ``slack`` 0 and ``wall_h_min`` inf (no QP, no walls); ``intervened`` /
``intervened_any``: the command changed by more than ``intervention_tol`` (default 1%) /
1e-9 of an actuator range, as for the CBF filter.

Coasted neighbours. Under dropout the filter also gets the neighbours it missed this step
but received ``k`` steps before, coasted in straight flight
(:func:`layered_atm.perception.coasted_pairs`); as for the CBF filter, such a pair's zone
is S + e_k (:func:`safety.cbf_filter.manoeuvre_error_m`: how far the neighbour can have
manoeuvred since).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from layered_atm.config import SEPARATION_KM, DynamicsConfig
from layered_atm.dynamics import wrap_angle
from layered_atm.perception import SensedWorld, coasted_pairs, perceived_pairs
from layered_atm.units import KM_TO_M
from layered_atm.validation import ConfigError, require_positive, require_range
from safety.barriers import EPS_W2
from safety.cbf_filter import ANY_CHANGE, command_change, input_box, manoeuvre_error_m
from safety.qp import STATUS_INACTIVE, STATUS_NOMINAL, STATUS_SOLVED


@dataclass(frozen=True)
class MVPConfig:
    """MVP settings (units in the field names; factors dimensionless)."""

    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    separation_km: float = SEPARATION_KM
    margin_factor: float = 1.05
    lookahead_s: float = 30.0
    sensing_range_km: float = 6.0
    responsibility: float = 0.5
    head_on_m: float = 10.0
    intervention_tol: float = 0.01

    def validate(self) -> None:
        self.dynamics.validate()
        require_positive("separation_km", self.separation_km)
        require_range("margin_factor", self.margin_factor, 1.0, 10.0)
        require_positive("lookahead_s", self.lookahead_s)
        if self.lookahead_s < self.dynamics.dt_s:
            raise ConfigError(
                f"lookahead_s={self.lookahead_s} must be >= dynamics.dt_s ({self.dynamics.dt_s})"
            )
        require_positive("sensing_range_km", self.sensing_range_km)
        need = 2.0 * self.dynamics.v_max_mps * (self.lookahead_s + self.dynamics.dt_s)
        need += self.zone_m
        if self.sensing_range_km * KM_TO_M < need:
            raise ConfigError(
                f"sensing_range_km={self.sensing_range_km} is shorter than the look-ahead "
                f"needs ({need / KM_TO_M:.2f} km = 2 v_max (lookahead_s + dt) + "
                "margin_factor x separation)"
            )
        require_range("responsibility", self.responsibility, 0.0, 1.0)
        if self.responsibility <= 0:
            raise ConfigError("responsibility must be in (0, 1]")
        require_positive("head_on_m", self.head_on_m)
        require_positive("intervention_tol", self.intervention_tol)

    @property
    def zone_m(self) -> float:
        """The resolution zone S = margin_factor x separation (m)."""
        return self.margin_factor * self.separation_km * KM_TO_M


class MVPFilter:
    """Memoryless MVP conflict resolution; ``filter_world`` is the :class:`layered_atm.Stack`
    hook (module docstring)."""

    def __init__(self, config: MVPConfig | None = None) -> None:
        self.config = config or MVPConfig()
        self.config.validate()

    def filter_world(
        self,
        state: np.ndarray,
        active: np.ndarray,
        nominal: np.ndarray,
        v_max_mps: np.ndarray,
        corridor: dict[str, np.ndarray] | None = None,
        sensed: SensedWorld | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``state (E,N,4)``, ``active (E,N)``, ``nominal (E,N,2)``, ``v_max_mps (E,N)``;
        ``corridor`` is ignored; ``sensed`` (an off-nominal world's perception,
        :class:`~layered_atm.perception.SensedWorld`): the neighbours as sensed, as for
        :meth:`safety.CBFFilter.filter_world`, and the declared actuator limits. Returns
        the commands ``(E, N, 2)`` and the info record (``(E, N)`` arrays;
        ``nominal``/``certified`` ``(E, N, 2)``)."""
        cfg = self.config
        dyn = cfg.dynamics
        state = np.asarray(state, dtype=np.float64)
        if state.ndim != 3 or state.shape[2] != 4:
            raise ConfigError(f"state has shape {state.shape}; expected (E, N, 4)")
        E, N, _ = state.shape
        active = np.asarray(active)
        if active.shape != (E, N) or active.dtype != bool:
            raise ConfigError(f"active must be a bool array of shape {(E, N)}")
        nominal = np.asarray(nominal, dtype=np.float64)
        if nominal.shape != (E, N, 2):
            raise ConfigError(f"nominal has shape {nominal.shape}; expected {(E, N, 2)}")
        if not np.isfinite(state[active]).all() or not np.isfinite(nominal[active]).all():
            raise ConfigError("state or nominal contains NaN or infinite values (active aircraft)")
        vmax = np.broadcast_to(np.asarray(v_max_mps, dtype=np.float64), (E, N))
        if not np.isfinite(vmax[active]).all() or np.any(vmax[active] < dyn.v_min_mps):
            raise ConfigError("v_max_mps must be finite and >= dynamics v_min")

        flat = np.flatnonzero(active.ravel())
        own = state.reshape(-1, 4)[flat]
        nom = nominal.reshape(-1, 2)[flat]
        vm = vmax.ravel()[flat]
        B = own.shape[0]
        r2 = (cfg.sensing_range_km * KM_TO_M) ** 2
        oi, z, _ = perceived_pairs(state, active, r2, sensed)
        S = np.full(oi.size, cfg.zone_m)  # the resolution zone of each pair
        if sensed is not None and sensed.recent is not None:
            c_own, c_z, _, c_age = coasted_pairs(state, active, r2, sensed)
            oi = np.concatenate((oi, c_own))
            z = np.concatenate((z, c_z))
            S = np.concatenate((S, cfg.zone_m + manoeuvre_error_m(dyn, c_age * dyn.dt_s)))

        # relative geometry per directed pair (i = own, j = neighbour)
        vel = own[:, 3:4] * np.column_stack((np.cos(own[:, 2]), np.sin(own[:, 2])))
        vel_j = z[:, 7:8] * np.column_stack((np.cos(z[:, 6]), np.sin(z[:, 6])))
        r = z[:, 4:6] - z[:, 0:2]
        w = vel_j - vel[oi]
        w2 = np.maximum((w * w).sum(axis=1), EPS_W2)
        t_cpa = -(r * w).sum(axis=1) / w2
        m = r + t_cpa[:, None] * w
        miss = np.hypot(m[:, 0], m[:, 1])
        half = np.sqrt(np.maximum(S * S - miss * miss, 0.0)) / np.sqrt(w2)
        conflict = (miss < S) & (t_cpa - half <= cfg.lookahead_s) & (t_cpa + half >= 0.0)
        m_T = r + np.clip(t_cpa, 0.0, cfg.lookahead_s)[:, None] * w
        h = (m_T * m_T).sum(axis=1) / (S * S) - 1.0

        # resolution of each conflict pair
        c = np.flatnonzero(conflict)
        rc, mc, dc = r[c], m[c], miss[c]
        dist = np.maximum(np.hypot(rc[:, 0], rc[:, 1]), 1e-9)  # coincident: no direction
        head_on = dc <= cfg.head_on_m
        perp = np.column_stack((-rc[:, 1], rc[:, 0])) * (cfg.head_on_m / dist)[:, None]
        mc = np.where(head_on[:, None], perp, mc)
        dc = np.where(head_on, cfg.head_on_m, dc)
        Sc = S[c]
        outside = (Sc < dist) & (dc < dist)
        ratio_s = np.minimum(Sc / dist, 1.0)
        ratio_m = np.minimum(dc / dist, 1.0)
        e = np.where(outside, np.cos(np.arcsin(ratio_s) - np.arcsin(ratio_m)), 1.0)
        D = np.where(outside, Sc / e - dc, Sc - dc)
        tau = np.maximum(np.abs(t_cpa[c]), dyn.dt_s)
        dv = -cfg.responsibility * (D / (dc * tau))[:, None] * mc
        dV = np.column_stack(
            (
                np.bincount(oi[c], weights=dv[:, 0], minlength=B),
                np.bincount(oi[c], weights=dv[:, 1], minlength=B),
            )
        )
        n_conf = np.bincount(oi[c], minlength=B)

        # target velocity -> turn rate and acceleration within the limits
        target = vel + dV
        speed = np.hypot(target[:, 0], target[:, 1])
        limits = None if sensed is None else sensed.flat_limits(flat)
        lo, hi = input_box(own, dyn, vm, limits)
        turn = wrap_angle(np.arctan2(target[:, 1], target[:, 0]) - own[:, 2])
        cmd = np.column_stack(
            (
                np.clip(turn / dyn.dt_s, lo[:, 0], hi[:, 0]),
                np.clip((speed - own[:, 3]) / dyn.dt_s, lo[:, 1], hi[:, 1]),
            )
        )
        resolving = n_conf > 0
        u = np.where(resolving[:, None], cmd, nom)
        d_omega = u[:, 0] - nom[:, 0]
        d_a = u[:, 1] - nom[:, 1]
        change = command_change(d_omega, d_a, dyn)
        h_min = np.full(B, np.inf)
        np.minimum.at(h_min, oi, h)
        per_aircraft = {
            "intervened": change > cfg.intervention_tol,
            "intervened_any": change > ANY_CHANGE,
            "delta_omega": d_omega,
            "delta_a": d_a,
            "active_constraints": n_conf,
            "rows": np.bincount(oi, minlength=B),
            "slack": np.zeros(B),
            "infeasible": resolving & ((speed < dyn.v_min_mps) | (speed > vm)),
            "status": np.where(resolving, STATUS_SOLVED, STATUS_NOMINAL),
            "h_min": h_min,
            "wall_h_min": np.full(B, np.inf),
        }
        safe = nominal.copy()
        safe.reshape(-1, 2)[flat] = u
        info: dict[str, np.ndarray] = {}
        for key, val in per_aircraft.items():
            full = np.zeros(E * N, dtype=val.dtype)
            if key == "status":
                full[:] = STATUS_INACTIVE
            full[flat] = val
            info[key] = full.reshape(E, N)
        info["nominal"] = nominal.copy()
        info["certified"] = safe.copy()
        return safe, info
