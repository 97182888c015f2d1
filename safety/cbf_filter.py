"""Decentralised discrete-time CBF-QP safety filter (tactical layer).

Each aircraft i, from its own state x_i, its nominal command u_nom,i = (omega, a) and the
observed states x_j of the neighbours within ``sensing_range_km`` (their commands are
unknown), computes

    u_i = argmin  w_omega (omega - omega_nom)^2 + w_a (a - a_nom)^2 + rho_1 s + rho_2 s^2
          s.t.    g_ij . u >= g_ij . u_bar - Delta_ij(u_bar) - share * c0_ij - s   (every j)
                  |omega| <= omega_max
                  max(a_min, (v_min - v)/dt) <= a <= min(a_max, (v_max_i - v)/dt)
                  s >= 0

with the barrier terms of :mod:`safety.barriers` (discrete condition
c(X, u) = psi(F(X, u)) - (1 - gamma) psi(X) >= 0, reciprocal share = 1/2, tie-break
gradient) and the solvers of :mod:`safety.qp`. Weights are normalised,
w_omega = weight_omega / omega_max^2 and w_a = weight_accel / (a_max - a_min)^2.

Linearisation (SQP). u_bar starts at the box-clipped nominal; rows are re-linearised at
the QP solution for ``sqp_iterations`` passes (only aircraft whose rows bind). At
u_bar = nominal the row is the exact nonlinear condition, so a nominal command that
satisfies every barrier is returned unchanged (minimal modification).

Separation used by the barriers: ``s = separation + margin`` for ``closest_approach``
(h >= 0 already certifies the whole straight segment of a step); for ``hocbf_distance``
``s = sqrt((separation + margin)^2 + (v_max dt)^2)``, so that two samples at distance
>= s imply a between-step distance >= separation + margin for relative steps up to
2 v_max dt.

Rows that no box-feasible command can violate (min over the box of g . u >= lb) are
dropped exactly; at most ``max_rows`` remaining rows (the most violated at u_bar) are kept
per aircraft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from layered_atm.config import DynamicsConfig
from layered_atm.units import KM_TO_M
from layered_atm.validation import ConfigError, require_choice, require_positive, require_range
from safety.barriers import BARRIERS, PARAM_NAMES, BarrierModel, get_barrier_model
from safety.qp import (
    STATUS_INACTIVE,
    STATUS_NOMINAL,
    STATUS_SLACK,
    QPBatch,
    QPSolution,
    ReferenceSolver,
    solve_batch,
)

SOLVERS = ("fast", "cvxpy")


@dataclass(frozen=True)
class CBFConfig:
    """Safety-filter settings (units in the field names; gains dimensionless)."""

    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    barrier: str = "closest_approach"
    separation_km: float = 0.15
    margin_m: float = 10.0
    horizon_s: float = 30.0
    gamma: float = 0.3
    gamma2: float = 0.3
    sensing_range_km: float = 6.0
    tie_break_m: float = 10.0
    responsibility: float = 0.5
    weight_omega: float = 1.0
    weight_accel: float = 1.0
    slack_linear: float = 1e3
    slack_quadratic: float = 1e2
    max_rows: int = 8
    sqp_iterations: int = 2
    solver: str = "fast"
    backend: str = "auto"
    intervention_tol: float = 1e-6
    corridor_walls: bool = False

    def validate(self) -> None:
        self.dynamics.validate()
        require_choice("barrier", self.barrier, tuple(BARRIERS))
        require_choice("solver", self.solver, SOLVERS)
        require_choice("backend", self.backend, ("auto", "compiled", "casadi"))
        require_positive("separation_km", self.separation_km)
        require_positive("margin_m", self.margin_m, allow_zero=True)
        require_positive("horizon_s", self.horizon_s)
        if self.horizon_s < self.dynamics.dt_s:
            raise ConfigError(f"horizon_s={self.horizon_s} must be >= dynamics.dt_s "
                              f"({self.dynamics.dt_s}) to certify between-step separation")
        for name in ("gamma", "gamma2"):
            val = getattr(self, name)
            require_range(name, val, 0.0, 1.0)
            if val <= 0.0:
                raise ConfigError(f"{name}={val!r} must be in (0, 1]")
        require_positive("tie_break_m", self.tie_break_m, allow_zero=True)
        require_range("responsibility", self.responsibility, 0.0, 1.0)
        if self.responsibility <= 0:
            raise ConfigError("responsibility must be in (0, 1]")
        for name in ("weight_omega", "weight_accel", "slack_linear", "slack_quadratic",
                     "intervention_tol"):
            require_positive(name, getattr(self, name))
        for name in ("max_rows", "sqp_iterations"):
            val = getattr(self, name)
            if not isinstance(val, int) or isinstance(val, bool) or val < 1:
                raise ConfigError(f"{name}={val!r} must be an integer >= 1")
        need = 2.0 * self.dynamics.v_max_mps * (self.horizon_s + self.dynamics.dt_s) \
            + self.separation_m
        if self.sensing_range_m < need:
            raise ConfigError(
                f"sensing_range_km={self.sensing_range_km} is shorter than the barrier look-ahead "
                f"needs ({need / KM_TO_M:.2f} km = 2 v_max (horizon_s + dt) + separation)"
            )
        if self.corridor_walls:
            raise ConfigError("corridor_walls=True is not implemented yet (off by default)")

    @property
    def separation_m(self) -> float:
        return self.separation_km * KM_TO_M

    @property
    def sensing_range_m(self) -> float:
        return self.sensing_range_km * KM_TO_M

    @property
    def barrier_separation_m(self) -> float:
        """Separation s inside the barrier (margin and, for hocbf, the sampling allowance)."""
        s = self.separation_m + self.margin_m
        if self.barrier == "hocbf_distance":
            s = math.hypot(s, self.dynamics.v_max_mps * self.dynamics.dt_s)
        return s

    @property
    def weights(self) -> np.ndarray:
        d = self.dynamics
        return np.array([self.weight_omega / d.omega_max_radps ** 2,
                         self.weight_accel / (d.a_max_mps2 - d.a_min_mps2) ** 2])

    def barrier_params(self) -> np.ndarray:
        vals = {"sep_m": self.barrier_separation_m, "horizon_s": self.horizon_s,
                "dt_s": self.dynamics.dt_s, "gamma1": self.gamma, "gamma2": self.gamma2,
                "tie_m": self.tie_break_m}
        return np.array([vals[n] for n in PARAM_NAMES], dtype=np.float64)


def input_box(state: np.ndarray, dyn: DynamicsConfig, v_max_mps: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Hard rows as a box ``lo, hi (B, 2)``: actuator limits and v_min <= v + dt a <= v_max_i.

    If the speed is already outside [v_min, v_max_i] the speed row is capped at the actuator
    limit (the closest achievable speed), so the box is never empty.
    """
    v = state[:, 3]
    dt = dyn.dt_s
    B = state.shape[0]
    lo = np.empty((B, 2))
    hi = np.empty((B, 2))
    lo[:, 0], hi[:, 0] = -dyn.omega_max_radps, dyn.omega_max_radps
    lo[:, 1] = np.maximum(dyn.a_min_mps2, np.minimum((dyn.v_min_mps - v) / dt, dyn.a_max_mps2))
    hi[:, 1] = np.minimum(dyn.a_max_mps2, np.maximum((v_max_mps - v) / dt, dyn.a_min_mps2))
    hi[:, 1] = np.maximum(hi[:, 1], lo[:, 1])
    return lo, hi


class CBFFilter:
    """Decentralised CBF-QP filter; ``filter_world`` is the :class:`layered_atm.Stack` hook."""

    def __init__(self, config: CBFConfig | None = None) -> None:
        self.config = config or CBFConfig()
        self.config.validate()
        self.model: BarrierModel = get_barrier_model(self.config.barrier, self.config.backend)
        self.params = self.config.barrier_params()
        self._reference: ReferenceSolver | None = None

    # ------------------------------------------------------------------ public API
    def filter(
        self,
        own: np.ndarray,
        nominal: np.ndarray,
        neighbors: np.ndarray,
        neighbor_mask: np.ndarray | None = None,
        v_max_mps: np.ndarray | float | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Batched per-aircraft call on observed neighbour sets.

        ``own (B,4)`` states [m, m, rad, m/s], ``nominal (B,2)`` [rad/s, m/s^2],
        ``neighbors (B,M,4)`` observed neighbour states, ``neighbor_mask (B,M)`` (True =
        observed; default all), ``v_max_mps`` scalar or ``(B,)`` (default dynamics v_max).
        Neighbours beyond ``sensing_range_km`` are ignored. Returns ``(safe (B,2), info)``.
        """
        own = _array("own", own, (None, 4))
        B = own.shape[0]
        nominal = _array("nominal", nominal, (B, 2))
        nb = np.asarray(neighbors, dtype=np.float64)
        if nb.ndim != 3 or nb.shape[0] != B or nb.shape[2] != 4:
            raise ConfigError(f"neighbors has shape {nb.shape}; expected ({B}, M, 4)")
        if neighbor_mask is None:
            mask = np.ones(nb.shape[:2], dtype=bool)
        else:
            mask = np.asarray(neighbor_mask)
            if mask.shape != nb.shape[:2] or mask.dtype != bool:
                raise ConfigError(f"neighbor_mask must be a bool array of shape {nb.shape[:2]}")
        if not np.isfinite(nb[mask]).all():
            raise ConfigError("neighbors contains NaN or infinite values (in observed entries)")
        vmax = self._vmax(v_max_mps, (B,))
        d = np.hypot(nb[..., 0] - own[:, None, 0], nb[..., 1] - own[:, None, 1])
        mask = mask & (d <= self.config.sensing_range_m)
        bi, bk = np.nonzero(mask)
        return self._filter_pairs(own, nominal, vmax, bi, nb[bi, bk])

    def filter_world(
        self, state: np.ndarray, active: np.ndarray, nominal: np.ndarray, v_max_mps: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``state (E,N,4)``, ``active (E,N)``, ``nominal (E,N,2)``, ``v_max_mps (E,N)``.

        Inactive aircraft are ignored as neighbours and their command is returned unchanged.
        Info arrays are ``(E, N)`` (``nominal``/``certified`` are ``(E, N, 2)``).
        """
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
        if not np.isfinite(state[active]).all():
            raise ConfigError("state contains NaN or infinite values for an active aircraft")
        if not np.isfinite(nominal[active]).all():
            raise ConfigError("nominal contains NaN or infinite values for an active aircraft")
        vmax = self._vmax(v_max_mps, (E, N))
        flat = np.flatnonzero(active.ravel())
        own = state.reshape(-1, 4)[flat]
        # neighbour pairs among active aircraft of the same environment, within range
        pos = state[..., :2]
        diff = pos[:, :, None, :] - pos[:, None, :, :]
        dist2 = np.einsum("eijk,eijk->eij", diff, diff)
        pair = active[:, :, None] & active[:, None, :] & (dist2 <= self.config.sensing_range_m ** 2)
        pair[:, np.arange(N), np.arange(N)] = False
        e, i, j = np.nonzero(pair)
        to_compact = np.full(E * N, -1, dtype=np.intp)
        to_compact[flat] = np.arange(flat.size)
        own_idx = to_compact[e * N + i]
        safe_c, info_c = self._filter_pairs(
            own, nominal.reshape(-1, 2)[flat], vmax.ravel()[flat], own_idx,
            state.reshape(-1, 4)[e * N + j],
        )
        safe = nominal.copy()
        safe.reshape(-1, 2)[flat] = safe_c
        info: dict[str, np.ndarray] = {}
        for key, val in info_c.items():
            if key in ("nominal", "certified"):
                continue
            full = np.zeros((E * N,) + val.shape[1:], dtype=val.dtype)
            if key == "status":
                full[:] = STATUS_INACTIVE
            full[flat] = val
            info[key] = full.reshape((E, N) + val.shape[1:])
        info["nominal"] = nominal.copy()
        info["certified"] = safe.copy()
        return safe, info

    # ------------------------------------------------------------------ internals
    def _vmax(self, v_max_mps: Any, shape: tuple[int, ...]) -> np.ndarray:
        if v_max_mps is None:
            return np.full(shape, self.config.dynamics.v_max_mps)
        v = np.broadcast_to(np.asarray(v_max_mps, dtype=np.float64), shape)
        if not np.isfinite(v).all() or np.any(v < self.config.dynamics.v_min_mps):
            raise ConfigError("v_max_mps must be finite and >= dynamics v_min")
        return np.array(v)

    def _rows(self, own: np.ndarray, u_bar: np.ndarray, own_idx: np.ndarray,
              nb_states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linearised barrier rows per pair: g (P,2), lb (P,), h (P,)."""
        z = np.concatenate((own[own_idx], nb_states, u_bar[own_idx]), axis=1)
        out = self.model.evaluate_pairs(z, self.params)
        h, c0, delta, g = out[:, 0], out[:, 1], out[:, 2], out[:, 3:5]
        lb = np.einsum("pj,pj->p", g, u_bar[own_idx]) - delta - self.config.responsibility * c0
        return g, lb, h

    def _assemble(self, B: int, own_idx: np.ndarray, g: np.ndarray, lb: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray, u_bar: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Drop redundant rows, group by aircraft: G (B,K,2), lb (B,K), mask (B,K), n_rows (B,)."""
        gmin = np.minimum(g * lo[own_idx], g * hi[own_idx]).sum(axis=1)
        keep = np.flatnonzero(gmin < lb)
        n_rows = np.bincount(own_idx[keep], minlength=B)
        K = int(min(n_rows.max(initial=0), self.config.max_rows))
        G = np.zeros((B, K, 2))
        LB = np.zeros((B, K))
        mask = np.zeros((B, K), dtype=bool)
        if K == 0 or keep.size == 0:
            return G, LB, mask, n_rows
        oi = own_idx[keep]
        viol = lb[keep] - np.einsum("pj,pj->p", g[keep], u_bar[oi])
        order = np.lexsort((-viol, oi))  # by aircraft, most violated first
        oi, kp = oi[order], keep[order]
        start = np.searchsorted(oi, oi, side="left")
        rank = np.arange(oi.size) - start
        sel = rank < K
        G[oi[sel], rank[sel]] = g[kp[sel]]
        LB[oi[sel], rank[sel]] = lb[kp[sel]]
        mask[oi[sel], rank[sel]] = True
        return G, LB, mask, n_rows

    def _solve(self, qp: QPBatch) -> QPSolution:
        if self.config.solver == "fast":
            return solve_batch(qp)
        if self._reference is None:
            self._reference = ReferenceSolver(qp.weights, qp.slack_linear, qp.slack_quadratic)
        return self._reference.solve(qp)

    def _filter_pairs(self, own: np.ndarray, nominal: np.ndarray, vmax: np.ndarray,
                      own_idx: np.ndarray, nb_states: np.ndarray
                      ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        cfg = self.config
        B = own.shape[0]
        lo, hi = input_box(own, cfg.dynamics, vmax)
        u_bar = np.clip(nominal, lo, hi)
        u = u_bar.copy()
        s = np.zeros(B)
        status = np.full(B, STATUS_NOMINAL, dtype=np.int64)
        active = np.zeros(B, dtype=np.int64)
        n_rows = np.zeros(B, dtype=np.int64)
        h_min = np.full(B, np.inf)
        work = np.arange(B)  # aircraft (re)linearised in this pass
        pidx = np.arange(own_idx.size)  # their pairs
        for it in range(cfg.sqp_iterations):
            if work.size == 0 or pidx.size == 0:
                break
            g, lb, h = self._rows(own, u_bar, own_idx[pidx], nb_states[pidx])
            if it == 0:
                np.minimum.at(h_min, own_idx, h)
            # compact numbering of the aircraft in `work`
            local = np.full(B, -1, dtype=np.intp)
            local[work] = np.arange(work.size)
            li = local[own_idx[pidx]]
            G, LB, mask, nr = self._assemble(work.size, li, g, lb, lo[work], hi[work],
                                             u_bar[work])
            if it == 0:
                n_rows[work] = nr
            qp = QPBatch(G, LB, mask, lo[work], hi[work], nominal[work], cfg.weights,
                         cfg.slack_linear, cfg.slack_quadratic)
            sol = self._solve(qp)
            # a re-linearised pass may declare the nominal feasible although the exact
            # check of pass 0 rejected it: keep the previous iterate for those
            upd = sol.status != STATUS_NOMINAL if it > 0 else np.ones(work.size, dtype=bool)
            wu = work[upd]
            u[wu], s[wu], status[wu], active[wu] = (sol.u[upd], sol.s[upd], sol.status[upd],
                                                    sol.active[upd])
            moved = sol.status != STATUS_NOMINAL
            work = work[moved]
            u_bar[work] = u[work]
            in_work = np.zeros(B, dtype=bool)
            in_work[work] = True
            pidx = np.flatnonzero(in_work[own_idx])
        u = np.where(np.isfinite(u), u, np.clip(nominal, lo, hi))  # never NaN
        d_omega = u[:, 0] - nominal[:, 0]
        d_a = u[:, 1] - nominal[:, 1]
        d = cfg.dynamics
        change = np.maximum(np.abs(d_omega) / d.omega_max_radps,
                            np.abs(d_a) / (d.a_max_mps2 - d.a_min_mps2))
        info = {
            "intervened": change > cfg.intervention_tol,
            "delta_omega": d_omega,
            "delta_a": d_a,
            "active_constraints": active,
            "rows": n_rows,
            "slack": s,
            "infeasible": status == STATUS_SLACK,
            "status": status,
            "h_min": h_min,
            "nominal": nominal.copy(),
            "certified": u.copy(),
        }
        return u, info


def _array(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    ok = arr.ndim == len(shape) and all(s is None or s == n for s, n in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("B" if s is None else str(s) for s in shape) + ")"
        raise ConfigError(f"{name} has shape {arr.shape}; expected {want}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ConfigError(f"{name} contains NaN or infinite values (first at index "
                          f"{tuple(int(i) for i in bad)})")
    return arr
