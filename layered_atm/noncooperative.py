"""Non-cooperative aircraft: ``count`` aircraft per episode that ignore the stack (the
policy and the safety filter) from ``start_s`` on, in one of three modes:

* ``route``: fly their route with the pursuit steering of the rule-based controller
  (:mod:`layered_atm.steering`) at full speed (acceleration at its limit);
* ``straight``: hold heading and speed (zero commands);
* ``frozen``: hold the last command the stack gave them before ``start_s`` (a stuck
  autopilot).

Their commands replace the stack's before the actuators (command delay, limits) act on
them. The other aircraft see them as any other traffic and are not told which they are,
unless ``declared``: then they are flagged in the perceived world
(:attr:`layered_atm.perception.SensedWorld.flagged`, e.g. a transponder status), and the
CBF filter of each other aircraft takes the whole of each pair's condition toward a
flagged neighbour (responsibility 1 instead of its share).

Detection (``detect_window_s``, 3 s by default; 0: off). Undeclared, an aircraft is also
flagged once it is seen not to yield, from the broadcast states alone (as a traffic
service's conformance monitor would): aircraft ``j`` is flagged at step t if, for some
aircraft ``i`` within ``sensing_range_m``, over the steps t - W .. t (W =
``detect_window_s / dt`` plus the sensing and command delays in steps: an aircraft's
reaction shows in the states the others receive that much later)

* the two are in predicted conflict at each step, the closest approach in straight
  flight over ``detect_horizon_s`` closer than the separation,
  miss(r_k, w_k) = min_{0 <= tau <= T} |r_k + tau w_k| < separation, k = t - W .. t;
* and ``j``'s change of velocity over the window did not ease it: with ``i``'s velocity
  and the relative position of now, miss(r_t, V_i(t) - V_j(t)) <= miss(r_t, V_i(t) -
  V_j(t - W)) + ``detect_tol_m``.

An aircraft whose safety filter acts eases a conflict by its own command: its barrier
h < 0 there (its separation includes a margin), straight flight leaves the predicted
miss as it is, so its discrete condition c0 = h(F(X, 0)) - (1 - gamma) h(X) = gamma h <
0, and it must raise h by its own command, Delta_j >= -share c0 > 0, whatever the other
aircraft does. One that holds its velocity, or speeds into the conflict, does not yield
(or cannot, at its limits); taking the whole condition toward it is right in both cases.
That argument holds for a filter whose barrier predicts straight flight
(``closest_approach``). The ``turn_aware`` barrier predicts the routes: two aircraft
heading for one junction may be in straight-line conflict and not in conflict along
their routes, and neither filter acts, so the detection flags cooperative aircraft too.
On the merge network, rule-based controller, 20 aircraft, one non-cooperative aircraft,
400 s, seeds 4-8: the non-cooperative aircraft is flagged 7-25 steps against at most
2-8 for any other with ``closest_approach``, 1-20 against 2-10 with ``turn_aware``
(cooperative aircraft-steps flagged: 2-18 against 3-40 per episode). A false flag costs
conformance (the neighbours take the whole condition), not separation.
The separation record of :mod:`layered_atm.metrics` splits cooperative pairs from pairs
with a non-cooperative aircraft.

:func:`draw_roles` picks, per episode, which aircraft are non-cooperative and which are
faulty (:mod:`layered_atm.actuation`), at random from the episode's key and disjoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layered_atm.perception import sensed_pairs
from layered_atm.random_streams import CH_ROLE, uniform
from layered_atm.steering import pursuit_turn_rate
from layered_atm.validation import (
    ConfigError,
    require_choice,
    require_positive,
    require_whole_steps,
)

NONCOOP_MODES = ("route", "straight", "frozen")


@dataclass(frozen=True)
class NonCooperativeConfig:
    """``count`` non-cooperative aircraft per episode flying ``mode`` (one of
    :data:`NONCOOP_MODES`) from ``start_s`` (s) on, in a share ``episode_share`` of the
    episodes (drawn per episode from its key; 1: every episode), flagged to the others if
    ``declared`` (module docstring); none by default. ``detect_window_s`` (s, whole
    time steps; 0: off), ``detect_horizon_s`` (s), ``detect_tol_m`` (m): the
    detection of aircraft that do not yield (module docstring, "Detection"), on in every
    off-nominal world whether or not it has non-cooperative aircraft."""

    count: int = 0
    mode: str = "route"
    start_s: float = 0.0
    episode_share: float = 1.0
    declared: bool = False
    detect_window_s: float = 3.0
    detect_horizon_s: float = 20.0
    detect_tol_m: float = 1.0

    def detect_steps(self, dt_s: float) -> int:
        """W, the steps of the detection window (0: no detection)."""
        return int(round(self.detect_window_s / dt_s))

    @property
    def enabled(self) -> bool:
        return self.count > 0

    def validate(self, dt_s: float = 1.0) -> None:
        p = "noncooperative."
        if isinstance(self.count, bool) or not isinstance(self.count, int) or self.count < 0:
            raise ConfigError(f"{p}count={self.count!r} must be an integer >= 0")
        require_choice(p + "mode", self.mode, NONCOOP_MODES)
        require_positive(p + "start_s", self.start_s, allow_zero=True)
        if not isinstance(self.declared, bool):
            raise ConfigError(f"{p}declared must be true or false")
        if not 0.0 <= self.episode_share <= 1.0:
            raise ConfigError(f"{p}episode_share={self.episode_share!r} must be in [0, 1]")
        require_positive(p + "detect_window_s", self.detect_window_s, allow_zero=True)
        require_positive(p + "detect_horizon_s", self.detect_horizon_s)
        require_positive(p + "detect_tol_m", self.detect_tol_m, allow_zero=True)
        require_whole_steps(p + "detect_window_s", self.detect_window_s, dt_s)


def draw_roles(
    key: np.ndarray, n: int, noncoop: int, faults: int, noncoop_share: float = 1.0
) -> tuple[np.ndarray, ...]:
    """``(noncooperative, faulty)`` masks ``(E, N)`` of the episodes keyed ``key (E,)``:
    the aircraft in a random order (per episode), the first ``noncoop`` non-cooperative
    (in a share ``noncoop_share`` of the episodes, drawn per episode; in the others
    none), the next ``faults`` faulty."""
    if noncoop + faults > n:
        raise ConfigError(
            f"noncooperative.count + actuation.faults = {noncoop + faults} exceeds the "
            f"number of aircraft ({n})"
        )
    rank = np.argsort(np.argsort(uniform(key[:, None], CH_ROLE, np.arange(n)[None, :]), -1), -1)
    with_noncoop = uniform(key, CH_ROLE, -1) < noncoop_share
    return (rank < noncoop) & with_noncoop[:, None], (rank >= noncoop) & (rank < noncoop + faults)


def override_commands(
    cfg: NonCooperativeConfig,
    command: np.ndarray,
    noncoop: np.ndarray,
    frozen: np.ndarray,
    t_s: np.ndarray,
    obs: object,
    limits: np.ndarray,
) -> np.ndarray:
    """The stack's ``command (E, N, 2)`` with the non-cooperative aircraft's replaced
    (module docstring), at episode time ``t_s (E,)``. ``frozen (E, N, 2)`` is updated in
    place with the commands given before ``start_s`` (mode ``frozen``); ``obs`` is the
    observation the commands were taken from (each aircraft's own state and corridor),
    ``limits (E, N, 3)`` the aircraft's actuator limits."""
    before = (t_s < cfg.start_s - 1e-9)[:, None]
    if cfg.mode == "frozen":
        frozen[:] = np.where((before & noncoop)[..., None], command, frozen)
    takeover = noncoop & ~before
    if not takeover.any():
        return command
    if cfg.mode == "straight":
        own = np.zeros_like(command)
    elif cfg.mode == "frozen":
        own = frozen
    else:
        omega = pursuit_turn_rate(
            obs.state,
            obs.corridor_entry,
            obs.corridor_axis,
            obs.corridor_length,
            obs.goal,
            limits[..., 0],
        )
        own = np.stack([omega, limits[..., 2]], axis=-1)
    return np.where(takeover[..., None], own, command)


def _velocity(state: np.ndarray) -> np.ndarray:
    """Ground velocity ``(P, 2)`` (m/s) of states ``(P, 4)``."""
    return state[:, 3:4] * np.column_stack((np.cos(state[:, 2]), np.sin(state[:, 2])))


def _miss_m(r: np.ndarray, w: np.ndarray, horizon_s: float) -> np.ndarray:
    """The closest approach (m) over ``[0, horizon_s]`` of relative position ``r (P, 2)``
    (m) moving at ``w (P, 2)`` (m/s) in straight flight."""
    w2 = (w * w).sum(1)
    tau = np.clip(-(r * w).sum(1) / np.maximum(w2, 1e-9), 0.0, horizon_s)
    m = r + tau[:, None] * w
    return np.hypot(m[:, 0], m[:, 1])


def non_yielding(
    others: np.ndarray,
    visible: np.ndarray,
    recent: np.ndarray,
    recent_visible: np.ndarray,
    cfg: NonCooperativeConfig,
    window: int,
    separation_m: float,
    range_m: float,
) -> np.ndarray:
    """The aircraft ``(E, N)`` seen not to yield (module docstring, "Detection") from the
    broadcast states ``others (E, N, 4)`` (``visible (E, N)``) now and ``recent (E, K, N,
    4)`` (``recent_visible``) of the ``K >= window`` steps before, the latest first."""
    E, N = visible.shape
    out = np.zeros((E, N), dtype=bool)
    if window == 0:
        return out
    zero_key, zero_step = np.zeros(E, dtype=np.uint64), np.zeros(E, dtype=np.int64)
    own_idx, z, nb = sensed_pairs(
        others, others, visible, visible, range_m**2, zero_key, zero_step, 0.0
    )
    flat_i = np.flatnonzero(visible.ravel())[own_idx]
    e, i, j = flat_i // N, flat_i % N, nb % N
    T = cfg.detect_horizon_s
    r = z[:, 4:6] - z[:, 0:2]
    v_i, v_j = _velocity(z[:, 0:4]), _velocity(z[:, 4:8])
    miss_now = _miss_m(r, v_j - v_i, T)
    keep = miss_now < separation_m
    e, i, j, r, v_i, miss_now = e[keep], i[keep], j[keep], r[keep], v_i[keep], miss_now[keep]
    ok = np.ones(e.size, dtype=bool)
    for k in range(1, window + 1):
        a, b = recent[e, k - 1, i], recent[e, k - 1, j]
        ok &= recent_visible[e, k - 1, i] & recent_visible[e, k - 1, j]
        ok &= _miss_m(b[:, :2] - a[:, :2], _velocity(b) - _velocity(a), T) < separation_m
    v_then = _velocity(recent[e, window - 1, j])
    ok &= miss_now <= _miss_m(r, v_then - v_i, T) + cfg.detect_tol_m
    out[e[ok], j[ok]] = True
    return out
