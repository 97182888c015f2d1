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
c(X, u) = psi(F(X, u)) - (1 - gamma) psi(X) >= 0, reciprocal share = ``responsibility``
(1/2), tie-break gradient) and the solvers of :mod:`safety.qp`. Toward a neighbour
flagged as non-cooperative (``SensedWorld.flagged``, :mod:`layered_atm.noncooperative`
with ``declared``) the share is 1: it will not take its half. Weights are normalised,
w_omega = weight_omega / omega_max^2 and w_a = weight_accel / (a_max - a_min)^2.

Speed first (the defaults per dynamics profile, :data:`PROFILE_DEFAULTS`). Under the
``paper`` profile (0.075 rad/s) a turn is slow to take effect and takes an aircraft out
of its corridor, while the conflicts of corridor traffic (in trail, at merges) can be
resolved along track: ``weight_omega = 100`` makes a unit of turn-rate change (per
omega_max) cost 100 times a unit of acceleration change (per the acceleration range),
so the QP brakes or accelerates wherever the box allows and turns only where speed
cannot meet the rows; ``horizon_s = 20`` acts on conflicts closer in time, so that
streams the policy has already spaced trigger fewer corrections, and ``gamma = 1`` (the
one-step safe set: a command is changed only where it would put a pair into predicted
conflict at the next step) leaves the policy's command wherever the pair stays predicted
clear, however fast its predicted miss shrinks. The one-step set trusts the states it
reads and the commands it sends; wherever the filter is told otherwise (a lead time of
delays, ``lead_time_s``; a sensing error, ``sensing_error_m``; or ``off_nominal``: the
world has perception errors, delays, dropout, wind, degraded or non-cooperative
aircraft, as the evaluation harness declares from ``EnvConfig.off_nominal``)
``gamma = 0.6``, which starts the correction earlier and leaves room for what the
prediction misses (as for ``hocbf_distance``, whose barrier predicts nothing: the
distance itself). The
slack weights scale with the larger input weight, so that giving up a row (separation or
a wall) stays dearer than any command change. Compared with equal weights, 30 s and
gamma 0.3 (the README's filter table: the shipped ``default`` policy on the paper
networks) the corridor conformance with the filter rises and the share of modified
commands falls, with no loss of separation there. In the Monte-Carlo benchmark (40
aircraft in an 8 km square, random or pursuing nominals, far denser than corridor
traffic, 15 episodes), with the ``bearing`` evasion and the ``condition`` trigger at
gamma 0.6, 0.089 % and 0.019 % of the aircraft-steps are in loss of separation, against
0.011 % and 0.069 % for equal weights (with the ``paper`` fallback defaults, below, at
gamma 1 or 0.6, none). The price:
a head-on at 60 kt each (62 m/s closing) is seen late; the QP then needs slack and the
brake-and-turn-away fallback keeps the separation. Under ``authors_code`` (0.375 rad/s,
-5..10 m/s^2) turning is quick and cheap, and speed first loses separation against
pursuing neighbours, so it keeps equal weights, 30 s and gamma 0.3, with 4 SQP passes
and 16 rows per aircraft (0.006 % and 0.003 % of the aircraft-steps in loss of
separation in the Monte-Carlo benchmark over 15 episodes, random and adversarial
nominals).

Linearisation (SQP). u_bar starts at the box-clipped nominal; rows are re-linearised at
the QP solution for ``sqp_iterations`` passes (only aircraft whose rows bind). At
u_bar = nominal the row is the exact nonlinear condition, so a nominal command that
satisfies every barrier is returned unchanged (minimal modification).

Perception error. ``sensing_error_m`` is a declared bound on the error of a neighbour's
position relative to the aircraft's own, as the perception delivers it (noise, bias and
navigation error together, :mod:`layered_atm.perception`); it is added to the margin, so
that a pair kept at ``separation + margin + sensing_error_m`` as sensed is at least
``separation + margin`` apart in truth whenever the error stays within the bound. The
evaluation harness declares one standard deviation of the (tracked) relative error and,
with a sensing or command delay, how far a neighbour moved ahead in straight flight
can be from where its unseen commands take it
(:func:`experiments.trials.declared_sensing_error_m`).

Coasted neighbours. Under dropout the perception hands the filter, besides this step's
receptions, each neighbour it missed but received ``k`` steps before, moved ahead in
straight flight (``SensedWorld.recent``, :func:`layered_atm.perception.coasted_pairs`).
Since its last reception the neighbour may have turned and changed speed: within the
declared limits (omega_max, a_min, a_max of ``dynamics``) its position can be up to

    e_k = 1/2 sqrt((v_max omega_max)^2 + max(a_max, -a_min)^2) (k dt)^2

from the coasted one (3.5 m after 1 s, 88 m after 5 s under ``paper``), so its pair is
evaluated with the separation ``s + e_k`` (its barrier parameters; the rows, the
reciprocal share and the fallback are those of any pair). A neighbour missed longer than
the coasting time (``PerceptionConfig.coast_s``) is absent.

Choice of barrier (``barrier``; the default per dynamics profile, :func:`default_barrier`).
Four were flown against each other on the same trials (``python -m
experiments.ablations.filter_vs_none --scenario NET --agents 40 --trials 5 --controller
marl --variants-only --variants closest_approach route turn_aware``; C % / filter active
% (> 1% of an actuator range) / least exact separation km; the shipped ``default``
policy, ``paper`` dynamics):

    network        none          closest_approach     route                turn_aware
    merge          100.00/-/0.090 99.82/3.46/0.202   96.65/7.48/0.159    100.00/4.47/0.230
    double_merge   100.00/-/0.024 99.50/7.57/0.150   93.49/12.65/0.183   99.90/10.14/0.163
    split_merge    100.00/-/0.291 100.00/0.00/0.291  100.00/0.00/0.291   100.00/0.01/0.291
    combined       98.99/-/0.005  97.08/5.32/0.157   92.82/7.45/0.135    98.06/4.82/0.160

``closest_approach`` predicts straight flight over the look-ahead. It knows nothing of
the routes: two streams heading for one junction from opposite sides are predicted
through each other and out of the far side, which it resolves by turning them out of
their corridors or by the brake-and-turn-away command. ``route`` predicts each aircraft
along its route (the next seconds in straight flight besides). Its route part does not
depend on the headings, so the only lever it offers in a corridor is speed, and where
speed cannot meet a row the QP needs slack and the filter flies the fallback, a full-rate
turn; it also sees the merges' conflicts persist down the trunk (correctly), so it acts
more often. It stays an option (it never corrects two streams on parallel or diverging
corridors for their heading wander, tests/safety/test_route_barrier).

``turn_aware`` (:mod:`safety.barriers`: straight flight along the heading up to each
aircraft's next route turn, the next leg's direction after it, and straight flight over
the next 6 s besides) keeps what the two others each get right: the heading and speed
levers of ``closest_approach`` up to the turns, and the routes beyond them, so that two
streams heading for one junction are predicted onto the merge corridor, while a faster
aircraft that will turn in behind a slower one is seen closing on it. The 6 s of
straight flight hold an aircraft whose turn begins late: under ``paper`` dynamics a turn
of 75-90 deg at 55-80 m/s is an arc of 10-13 s that bulges outside the corner, and the
corner model alone predicted two aircraft due at one junction together apart on the
merge corridor while their arcs brought them together (2 of 96 held-out merges and 2 of
5 trials on ``examples/networks/opposed_merge.yaml`` below 0.15 km without the straight
part). It keeps the separation wherever the others do and the conformance closest to
the policy's alone: on 96 held-out merges (seeds 2026-2031) C 97.7 against 95.3 with
``closest_approach`` and 98.5 without a filter, no episode below 0.15 km (README). Hence
the default under ``paper``.

Under ``authors_code`` (0.375 rad/s turns) ``turn_aware`` lost the separation in 1 of 5
double-merge trials (0.139 km: two aircraft 144 m apart at the junction both turning at
full rate in the same step, each filter passing its own command with the other's held at
zero, the reciprocal split's mixed term, which the margin covers at ``paper`` turn
rates), where ``closest_approach`` kept it: ``closest_approach`` stays the default there.

Its pair terms take about 7 times those of ``closest_approach`` (1,816 instructions
against 204; ``benchmarks/bench_barrier_terms.py``); the filter's pair culling
(:mod:`safety.pair_cull`) transcribes its row too, so casadi evaluates only the pairs
whose rows may remain, and a pair in which neither aircraft can turn within the
look-ahead takes a straight form of the row at about the cost of the
``closest_approach`` one (:mod:`safety.turn_row`). Where many aircraft near their turns
it costs about twice the ``closest_approach`` filter (README, "Safety filter and the
corridors").

Separation used by the barriers: ``s = separation + margin`` for ``closest_approach``,
``route`` and ``turn_aware``
(h >= 0 already certifies the whole straight segment of a step); for ``hocbf_distance``
``s = sqrt((separation + margin)^2 + (v_max dt)^2)``, so that two samples at distance
>= s imply a between-step distance >= separation + margin for relative steps up to
2 v_max dt.

Rows that no box-feasible command can violate (min over the box of g . u >= lb) are
dropped exactly; at most ``max_rows`` remaining rows (the most violated at u_bar) are kept
per aircraft (:mod:`safety.constraint_rows`, where the rows are defined).

Corridor walls: the airspace rows (``corridor_walls=True``; geometry from the
``corridor`` argument of :meth:`CBFFilter.filter_world`). An aircraft inside its corridor
(between the gate lines, inside the walls) gets two more rows, one per wall, from the
predicted lateral deviation d_p = d + t_w v_d (straight flight up to ``wall_horizon_s`` or
the exit gate line; :func:`safety.barriers.corridor_wall_barriers`):
h = (w/2 - margin -+ d_p)/(w/2). The prediction stops at the exit gate line, so the turn
through the junction beyond it is never a wall violation; after the exit gate line the
corridor is the next one of the route, whose rows start at its entry gate. The lateral
position itself has relative degree 2 in omega; the look-ahead makes it relative degree
1, as for the separation barrier (no HOCBF). Same discrete condition
c = h(F(x, u)) - (1 - gamma) h(x) >= 0 and linearisation, but no reciprocal split (the
aircraft takes the whole wall condition: lb = g . u_bar - c(u_bar)).

Priority: separation first, then the airspace. The wall rows are the QP's level-1 rows,
solved lexicographically after the separation rows (:mod:`safety.qp`, "Priority"): the
separation rows are met as well as they can be (slack s, stage 1), and the walls as well
as that separation allows (own slack s_a, stage 2; ``airspace_slack`` in the record). A
wall never costs separation, and a wall that cannot be met is reported through s_a,
never NaN; it is not ``infeasible`` (which is about separation).

Infeasible separation: brake and turn away. Where the QP needed slack (status
``STATUS_SLACK``, or ``STATUS_FALLBACK`` on a numerical failure) and its command u
fails the test of ``evade_trigger`` for some neighbour j, the command is replaced by the
evasion command. With epsilon = ``fallback_tol``:

* ``condition`` (the default under ``authors_code``): u violates the exact (nonlinear)
  separation condition by more than epsilon, Delta_ij(u) + share * c0_ij < -epsilon;
* ``safe_set`` (the default under ``paper``; the relative-degree-1 barriers only,
  :data:`safety.barriers.FIRST_ORDER`, the others take ``condition``): it does, and it
  also takes the pair out of the safe set at the next step, at its share:
  Delta_ij(u) + share * (c0_ij + (1 - gamma) h_ij) < -epsilon. Since c = h(F(X, u)) -
  (1 - gamma) h(X), the left side is aircraft i's part of h_ij(X_{k+1}) when j takes
  the rest (all of it against a neighbour that does not yield, share 1). So the QP's
  command is kept where the pair stays predicted clear over the horizon and only the
  gamma decay rate could not be met, which is what a pair closing fast from far away
  cannot meet (its predicted miss distance at the horizon shrinks by up to the closing
  speed each step): two streams converging on a merge 2.3 km apart, predicted 210 m
  clear in 20 s. With gamma = 1 the two tests are one.

The evasion command is a = lo_a = max(a_min, (v_min - v) / dt) (hardest braking) with a
full-rate turn chosen by ``evasion``:

* ``bearing`` (the default under ``authors_code``): omega = -omega_max if
  beta_k >= -beta_0, +omega_max otherwise, beta_k = wrap(atan2(p_k - p_i) - theta_i) in
  [-pi, pi), where k is the most critical neighbour (lowest barrier value h_ik) and
  beta_k its bearing from the own heading (positive: on the left): the aircraft turns in
  the sense that increases |beta_k|, a neighbour dead ahead (|beta_k| <= beta_0 = 1e-6
  rad, so that rounding cannot split a head-on) to the right, as both aircraft of a
  head-on do.
* ``predictive``: the best of six manoeuvres held over the evasion look-ahead of
  K_e = round(theta_e / (omega_max dt)) steps (theta_e = ``evade_turn_rad`` = 1 rad: as
  long as a full-rate turn takes to change the heading by theta_e; 13 s under
  ``paper``, 3 s under ``authors_code``):

    u_c   = (omega_c, a_c),   omega_c in {lo_omega, 0, hi_omega}   (right, straight, left)
                              a_c in {lo_a, clip(0, lo_a, hi_a)}   (braking, holding speed)
    x_c(k+1) = F(x_c(k), u_c)  (the simulator's Euler step, speed held >= v_min)
    d_cjk = |p_c(k) - (p_j + k dt v_j)|,   k = 1..K_e
    I_c   = sum_j sum_k max(0, s_j - d_cjk)^2        (intrusion, m^2)
    score_c = min_jk d_cjk  if I_c = 0,  else  -sqrt(I_c)

  over every neighbour j of the aircraft's pair list (received or coasted, in straight
  flight at its sensed velocity; s_j its barrier separation, widened for a coasted
  one). Braking comes first: of the three braking manoeuvres the one of largest score,
  the right turn wherever its score is within ``evade_tie_m`` = 1 m of the largest (a
  symmetric head-on is split to the right by both aircraft); a holding manoeuvre
  (largest score of the three) only where it scores more than ``evade_tie_m`` above
  every braking one: a leader braking into a follower closing from behind, which
  braking cannot help. A manoeuvre that keeps every neighbour beyond its separation
  scores its least distance, one that does not minus its root-sum-square intrusion.
* ``auto``: ``predictive`` where no lead time of delays is declared (``lead_time_s`` =
  0), ``bearing`` where one is: the predictive scores assume the manoeuvre acts at once.

Defaults (:data:`PROFILE_DEFAULTS`). Under ``paper``, ``auto`` and ``safe_set``. Without
corridors (``benchmarks/bench_safety_montecarlo.py``: random and adversarial nominals in
an 8 km square) ``predictive`` leaves no loss of separation where ``bearing``, whose side
can switch from step to step as the most critical neighbour changes, leaves a few, and
on opposite-direction lanes it keeps the separation where ``bearing`` turns an aircraft
toward a third one; ``safe_set`` keeps the QP's command where a pair closing fast from
far away stays predicted clear, so that fewer full-rate evasion turns take aircraft out
of their corridors. But the predictive scores assume that the neighbours fly straight
from the states the filter reads: with sensing 5 s late (``closest_approach``, the
off-nominal study's level 2) ``predictive`` brought pairs to 0.010-0.086 km where
``bearing``'s hardest braking and steadier turn kept 0.140, hence ``auto``. A command
delay bridged with the neighbours' intents (:mod:`layered_atm.actuation`) declares no
lead time: the states are those at the moment the command acts, and ``predictive``
keeps every cooperative pair separated with commands 3 and 5 s late
(``docs/off_nominal.md``). Under ``authors_code`` (quick turns,
gamma 0.3, where the decay rate binds far more often) ``bearing`` and ``condition``:
there ``safe_set`` lets adversarial pursuits of the Monte-Carlo benchmark close to a few
metres. The measurements: README, "Safety filter and the corridors".
Both inputs lie in the box (``input_box``): the command is never the nominal and never
accelerates (above v_min) into the conflict. Status ``STATUS_EVADE``, ``infeasible``
True.
A violation up to epsilon = 0.01 (the linearisation error) keeps the QP's command: the
margin covers it (h = (s_sep / s)^2 - 1 = -0.12 is the separation itself).
The wall rows are ignored by this command (separation first). It is applied after either
solver path, from the solver's u and status only. Braking slows the closure with a
neighbour ahead; against one closing from behind only the turn (and, for
``predictive``, holding speed) helps.

Intervention counts. ``intervened``: the command changed by more than
``intervention_tol`` (default 0.01, i.e. 1%) of an actuator range, max(|d omega| /
omega_max, |d a| / (a_max - a_min)); ``intervened_any``: by more than 1e-9 of it.

Implementation. Each SQP pass evaluates the pair (and wall) terms with the compiled
casadi function and builds every aircraft's rows from them with
:func:`safety.constraint_rows.build_rows` (compiled: rows, redundant-row drop, row
selection); the fast path solves the QPs with the compiled :func:`safety.qp.solve_pass`,
the cvxpy path solves the same QPs one at a time (:mod:`safety.qp_reference`). With the
``closest_approach`` or ``turn_aware`` barrier and ``pair_cull`` (default),
:meth:`CBFFilter.filter_world` takes each pass's pairs from
:class:`safety.pair_cull.CulledPairs`: the pair search
evaluates every pair's row at u_bar in compiled code and hands casadi only the rows that
may remain (at 10,000 city aircraft about 1 pair in 100). Culled rows are redundant rows,
so the commands and records are those of the uncut list (``pair_cull=False``), bit for
bit (tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from layered_atm import kernel_cache
from layered_atm.config import SEPARATION_KM, DynamicsConfig
from layered_atm.dynamics import step_dynamics, wrap_angle
from layered_atm.perception import SensedWorld, coasted_pairs, perceived_pairs
from layered_atm.units import KM_TO_M
from layered_atm.validation import (
    ConfigError,
    require_array,
    require_choice,
    require_positive,
    require_range,
)
from safety.barriers import (
    BARRIERS,
    FIRST_ORDER,
    PAIR_OUT,
    PARAM_NAMES,
    ROUTE_DIM,
    WALL_PARAM_NAMES,
    BarrierModel,
    WallModel,
    closest_approach,
    get_barrier_model,
    get_wall_model,
    turn_aware,
)
from safety.constraint_rows import build_rows
from safety.evasion import evasion_scores
from safety.pair_cull import CulledPairs
from safety.qp import (
    FEAS_TOL,
    STATUS_EVADE,
    STATUS_FALLBACK,
    STATUS_INACTIVE,
    STATUS_NOMINAL,
    STATUS_SLACK,
    STATUS_SOLVED,
    QPBatch,
    solve_pass,
)

if TYPE_CHECKING:
    from safety.qp_reference import ReferenceSolver

kernel_cache.configure()

SOLVERS = ("fast", "cvxpy")
ANY_CHANGE = 1e-9
"""Share of an actuator range above which ``intervened_any`` counts a command as changed."""
DEAD_AHEAD_RAD = 1e-6
"""Bearing within which the bearing evasion takes a neighbour as dead ahead (beta_0)."""
EVASIONS = ("bearing", "predictive", "auto")
EVADE_TRIGGERS = ("condition", "safe_set")


PROFILE_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {
        "barrier": "turn_aware",
        "weight_omega": 100.0,
        "horizon_s": 20.0,
        "gamma": (1.0, 0.6),
        "sqp_iterations": 2,
        "max_rows": 8,
        "evasion": "auto",
        "evade_trigger": "safe_set",
    },
    "authors_code": {
        "barrier": "closest_approach",
        "weight_omega": 1.0,
        "horizon_s": 30.0,
        "gamma": (0.3, 0.3),
        "sqp_iterations": 4,
        "max_rows": 16,
        "evasion": "bearing",
        "evade_trigger": "condition",
    },
}
"""Per dynamics profile, the defaults of the fields left at None (module docstring;
``barrier`` first, since the defaults of ``evade_trigger`` and ``gamma`` depend on it);
``gamma`` is (in the nominal world, where the filter is told of no lead time of delays,
no sensing error and no ``off_nominal`` world; otherwise, or for a barrier of relative
degree 2)."""


def default_barrier(profile: str) -> str:
    """The separation barrier a filter takes under the dynamics profile ``profile``
    (``paper`` or ``authors_code``) where its config names none."""
    if profile not in PROFILE_DEFAULTS:
        raise ConfigError(
            f"dynamics profile must be one of {sorted(PROFILE_DEFAULTS)}, got {profile!r}"
        )
    return PROFILE_DEFAULTS[profile]["barrier"]


@dataclass(frozen=True)
class CBFConfig:
    """Safety-filter settings (units in the field names; gains dimensionless).

    ``intervention_tol``: share of an actuator range (default 0.01 = 1%) above which a
    command counts as ``intervened``; ``fallback_tol``: violation of the separation
    condition (barrier units) above which an infeasible QP's command is replaced by the
    brake-and-turn-away command (module docstring); ``evasion``: how that command
    chooses its turn, ``bearing`` (away from the most critical neighbour),
    ``predictive`` (the best of six held manoeuvres: three turns, each braking or holding
    speed) or ``auto`` (``predictive`` where ``lead_time_s`` is 0, ``bearing`` where it
    is not); ``lead_time_s``: the declared lead time of delays (s: the sensing delay the
    time stamps bridge plus the command delay the latency compensation bridges with
    straight-flight predictions of the neighbours);
    ``off_nominal``: the world is declared off-nominal (perception errors, delays,
    dropout, wind, degraded or non-cooperative aircraft; it sets the default ``gamma``,
    module docstring "Speed first"); for ``predictive``, ``evade_turn_rad``: the heading
    change (rad) of a full-rate turn that sets the look-ahead, ``evade_tie_m``: how much
    worse (m) the right turn may score and still be chosen, and how much better a holding
    manoeuvre must score than every braking one; ``evade_trigger``: when the QP's command is
    replaced, ``condition`` or ``safe_set`` (module docstring, "Infeasible separation").

    ``pair_cull``: drop redundant ``closest_approach`` and ``turn_aware`` rows in the pair
    search, before casadi evaluates the barrier terms (exact: the same commands; module
    docstring, "Implementation"); off, every pair within range is evaluated.

    ``barrier``, ``weight_omega``, ``horizon_s``, ``gamma``, ``sqp_iterations``,
    ``max_rows``, ``evasion`` and ``evade_trigger`` left at None take the values of the
    dynamics profile (:data:`PROFILE_DEFAULTS`, module docstring "Speed first" and
    "Choice of barrier": ``turn_aware`` under ``paper``, ``closest_approach`` under
    ``authors_code``; ``gamma`` under
    ``paper`` is 1, or 0.6 where ``lead_time_s`` or ``sensing_error_m`` is declared,
    ``off_nominal`` is set or the barrier has relative degree 2; ``evade_trigger`` takes
    ``condition`` for a barrier of relative degree 2); ``slack_linear`` /
    ``slack_quadratic`` left at None are 1e3 / 1e2 times the larger of ``weight_omega``
    and ``weight_accel`` (so that giving up a row stays dearer than any command change);
    all resolved when the config is built.
    """

    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    barrier: str | None = None
    separation_km: float = SEPARATION_KM
    margin_m: float = 10.0
    sensing_error_m: float = 0.0
    lead_time_s: float = 0.0
    off_nominal: bool = False
    horizon_s: float | None = None
    gamma: float | None = None
    gamma2: float = 0.3
    sensing_range_km: float = 6.0
    tie_break_m: float = 10.0
    responsibility: float = 0.5
    weight_omega: float | None = None
    weight_accel: float = 1.0
    slack_linear: float | None = None
    slack_quadratic: float | None = None
    max_rows: int | None = None
    sqp_iterations: int | None = None
    solver: str = "fast"
    backend: str = "auto"
    intervention_tol: float = 0.01
    fallback_tol: float = 0.01
    evasion: str | None = None
    evade_trigger: str | None = None
    evade_turn_rad: float = 1.0
    evade_tie_m: float = 1.0
    corridor_walls: bool = False
    wall_margin_m: float = 10.0
    wall_horizon_s: float = 10.0
    pair_cull: bool = True

    def __post_init__(self) -> None:
        profile = PROFILE_DEFAULTS.get(self.dynamics.profile, PROFILE_DEFAULTS["paper"])
        for name, value in profile.items():
            if getattr(self, name) is None:
                if name == "evade_trigger" and self.barrier not in FIRST_ORDER:
                    value = "condition"  # safe_set needs a barrier of relative degree 1
                if name == "gamma":  # the one-step safe set needs a look-ahead barrier
                    value = (
                        value[1]
                        if self.lead_time_s or self.sensing_error_m or self.off_nominal
                        else value[0]
                        if self.barrier in FIRST_ORDER
                        else value[1]
                    )
                object.__setattr__(self, name, value)
        # giving up a row (separation or wall) must stay dearer than any command change
        top = max(self.weight_omega, self.weight_accel)
        for name, base in (("slack_linear", 1e3), ("slack_quadratic", 1e2)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, base * top)

    def validate(self) -> None:
        self.dynamics.validate()
        require_choice("barrier", self.barrier, tuple(BARRIERS))
        require_choice("solver", self.solver, SOLVERS)
        require_choice("backend", self.backend, ("auto", "compiled", "casadi"))
        require_positive("separation_km", self.separation_km)
        require_positive("margin_m", self.margin_m, allow_zero=True)
        require_positive("sensing_error_m", self.sensing_error_m, allow_zero=True)
        require_positive("lead_time_s", self.lead_time_s, allow_zero=True)
        require_positive("horizon_s", self.horizon_s)
        if self.horizon_s < self.dynamics.dt_s:
            raise ConfigError(
                f"horizon_s={self.horizon_s} must be >= dynamics.dt_s "
                f"({self.dynamics.dt_s}) to certify between-step separation"
            )
        for name in ("gamma", "gamma2"):
            val = getattr(self, name)
            require_range(name, val, 0.0, 1.0)
            if val <= 0.0:
                raise ConfigError(f"{name}={val!r} must be in (0, 1]")
        require_positive("tie_break_m", self.tie_break_m, allow_zero=True)
        require_positive("fallback_tol", self.fallback_tol, allow_zero=True)
        require_choice("evasion", self.evasion, EVASIONS)
        require_choice("evade_trigger", self.evade_trigger, EVADE_TRIGGERS)
        if self.evade_trigger == "safe_set" and self.barrier not in FIRST_ORDER:
            raise ConfigError(
                f"evade_trigger='safe_set' needs a barrier of relative degree 1 "
                f"({sorted(FIRST_ORDER)}); barrier={self.barrier!r} takes 'condition'"
            )
        require_positive("evade_turn_rad", self.evade_turn_rad)
        require_positive("evade_tie_m", self.evade_tie_m, allow_zero=True)
        require_range("responsibility", self.responsibility, 0.0, 1.0)
        if self.responsibility <= 0:
            raise ConfigError("responsibility must be in (0, 1]")
        for name in (
            "weight_omega",
            "weight_accel",
            "slack_linear",
            "slack_quadratic",
            "intervention_tol",
        ):
            require_positive(name, getattr(self, name))
        for name in ("max_rows", "sqp_iterations"):
            val = getattr(self, name)
            if not isinstance(val, int) or isinstance(val, bool) or val < 1:
                raise ConfigError(f"{name}={val!r} must be an integer >= 1")
        need = (
            2.0 * self.dynamics.v_max_mps * (self.horizon_s + self.dynamics.dt_s)
            + self.separation_m
        )
        if self.sensing_range_m < need:
            raise ConfigError(
                f"sensing_range_km={self.sensing_range_km} is shorter than the barrier look-ahead "
                f"needs ({need / KM_TO_M:.2f} km = 2 v_max (horizon_s + dt) + separation)"
            )
        for name in ("corridor_walls", "pair_cull", "off_nominal"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name}={getattr(self, name)!r} must be a bool")
        require_positive("wall_margin_m", self.wall_margin_m, allow_zero=True)
        require_positive("wall_horizon_s", self.wall_horizon_s)
        if self.wall_horizon_s < self.dynamics.dt_s:
            raise ConfigError(f"wall_horizon_s={self.wall_horizon_s} must be >= dynamics.dt_s")

    @property
    def separation_m(self) -> float:
        return self.separation_km * KM_TO_M

    @property
    def sensing_range_m(self) -> float:
        return self.sensing_range_km * KM_TO_M

    @property
    def predictive_evasion(self) -> bool:
        """Whether the evasion is ``predictive`` (``auto``: where no lead time is declared)."""
        return self.evasion == "predictive" or (self.evasion == "auto" and not self.lead_time_s)

    @property
    def barrier_separation_m(self) -> float:
        """Separation s inside the barrier (margins and, for hocbf, the sampling allowance)."""
        return self.coasted_separation_m(0)

    def coasted_separation_m(self, age: int) -> float:
        """The barrier separation toward a neighbour coasted for ``age`` steps (0: received
        this step, :attr:`barrier_separation_m`)."""
        s = self.separation_m + self.margin_m + self.sensing_error_m
        if age:
            s += float(manoeuvre_error_m(self.dynamics, age * self.dynamics.dt_s))
        if self.barrier == "hocbf_distance":
            s = math.hypot(s, self.dynamics.v_max_mps * self.dynamics.dt_s)
        return s

    @property
    def weights(self) -> np.ndarray:
        d = self.dynamics
        return np.array(
            [
                self.weight_omega / d.omega_max_radps**2,
                self.weight_accel / (d.a_max_mps2 - d.a_min_mps2) ** 2,
            ]
        )

    def wall_params(self) -> np.ndarray:
        vals = {
            "margin_m": self.wall_margin_m,
            "horizon_s": self.wall_horizon_s,
            "dt_s": self.dynamics.dt_s,
            "gamma": self.gamma,
        }
        return np.array([vals[n] for n in WALL_PARAM_NAMES], dtype=np.float64)

    def barrier_params(self, age: int = 0) -> np.ndarray:
        """The barrier parameters (:data:`safety.barriers.PARAM_NAMES`) toward a neighbour
        coasted for ``age`` steps (0: received this step)."""
        vals = {
            "sep_m": self.coasted_separation_m(age),
            "horizon_s": self.horizon_s,
            "dt_s": self.dynamics.dt_s,
            "gamma1": self.gamma,
            "gamma2": self.gamma2,
            "tie_m": self.tie_break_m,
        }
        return np.array([vals[n] for n in PARAM_NAMES], dtype=np.float64)


def manoeuvre_error_m(dyn: DynamicsConfig, lead_s: Any) -> Any:  # noqa: ANN401
    """1/2 sqrt((v_max omega_max)^2 + max(a_max, -a_min)^2) lead_s^2 (m): how far an
    aircraft within the limits of ``dyn`` can be, ``lead_s`` (s, a float or an array)
    after it was last seen, from where straight flight at its last velocity takes it
    (module docstring, "Coasted neighbours"; the lead time of delays,
    :func:`experiments.trials.declared_sensing_error_m`)."""
    accel = math.hypot(dyn.v_max_mps * dyn.omega_max_radps, max(dyn.a_max_mps2, -dyn.a_min_mps2))
    return 0.5 * accel * np.asarray(lead_s) ** 2


def input_box(
    state: np.ndarray,
    dyn: DynamicsConfig,
    v_max_mps: np.ndarray,
    limits: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Hard rows as a box ``lo, hi (B, 2)``: actuator limits and v_min <= v + dt a <= v_max_i.

    ``limits (B, 3)`` (omega_max rad/s, a_min, a_max m/s^2): each aircraft's own actuator
    limits where declared (degraded aircraft, :mod:`layered_atm.actuation`); else the
    profile's. If the speed is already outside [v_min, v_max_i] the speed row is capped at
    the actuator limit (the closest achievable speed), so the box is never empty.
    """
    v = state[:, 3]
    dt = dyn.dt_s
    B = state.shape[0]
    if limits is None:
        w_max, a_min, a_max = dyn.omega_max_radps, dyn.a_min_mps2, dyn.a_max_mps2
    else:
        w_max, a_min, a_max = limits[:, 0], limits[:, 1], limits[:, 2]
    lo = np.empty((B, 2))
    hi = np.empty((B, 2))
    lo[:, 0], hi[:, 0] = -w_max, w_max
    lo[:, 1] = np.maximum(a_min, np.minimum((dyn.v_min_mps - v) / dt, a_max))
    hi[:, 1] = np.minimum(a_max, np.maximum((v_max_mps - v) / dt, a_min))
    hi[:, 1] = np.maximum(hi[:, 1], lo[:, 1])
    return lo, hi


class CBFFilter:
    """Decentralised CBF-QP filter; ``filter_world`` is the :class:`layered_atm.Stack` hook."""

    def __init__(self, config: CBFConfig | None = None) -> None:
        self.config = config or CBFConfig()
        self.config.validate()
        self.model: BarrierModel = get_barrier_model(self.config.barrier, self.config.backend)
        self.params = self.config.barrier_params()
        self.wall_model: WallModel | None = None
        if self.config.corridor_walls:
            self.wall_model = get_wall_model(self.config.backend)
        self.wall_params = self.config.wall_params()
        self._reference: ReferenceSolver | None = None
        self._culls = self.config.pair_cull and self.model.formula in (closest_approach, turn_aware)
        dyn = self.config.dynamics
        self.evade_steps = max(
            1, round(self.config.evade_turn_rad / (dyn.omega_max_radps * dyn.dt_s))
        )

    # ------------------------------------------------------------------ public API
    @property
    def culls_pairs(self) -> bool:
        """Whether the pair search culls the redundant rows (``pair_cull`` and a barrier
        that :mod:`safety.pair_cull` transcribes: ``closest_approach``, ``turn_aware``)."""
        return self._culls

    def filter(
        self,
        own: np.ndarray,
        nominal: np.ndarray,
        neighbors: np.ndarray,
        neighbor_mask: np.ndarray | None = None,
        v_max_mps: np.ndarray | float | None = None,
        corridor: dict[str, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Batched per-aircraft call on observed neighbour sets.

        ``own (B,4)`` states [m, m, rad, m/s], ``nominal (B,2)`` [rad/s, m/s^2],
        ``neighbors (B,M,4)`` observed neighbour states, ``neighbor_mask (B,M)`` (True =
        observed; default all), ``v_max_mps`` scalar or ``(B,)`` (default dynamics v_max).
        Neighbours beyond ``sensing_range_km`` are ignored. ``corridor``: as in
        :meth:`filter_world` with shapes ``(B, 2)`` / ``(B,)``. Returns ``(safe (B,2), info)``.
        """
        own = require_array("own", own, (None, 4))
        B = own.shape[0]
        nominal = require_array("nominal", nominal, (B, 2))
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
        walls = None
        if corridor is not None and self.wall_model is not None:
            walls = self._wall_inputs(own, _corridor_geometry(corridor, (B,)))
        return self._filter_pairs(own, nominal, vmax, bi, nb[bi, bk], walls=walls)

    def filter_world(
        self,
        state: np.ndarray,
        active: np.ndarray,
        nominal: np.ndarray,
        v_max_mps: np.ndarray,
        corridor: dict[str, np.ndarray] | None = None,
        sensed: SensedWorld | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``state (E,N,4)``, ``active (E,N)``, ``nominal (E,N,2)``, ``v_max_mps (E,N)``.

        ``sensed`` (:class:`~layered_atm.perception.SensedWorld`, an off-nominal world's
        perception): each aircraft's neighbours are then the others as sensed (visible,
        not dropped, within range of its own position ``state``), not the true ``state``
        of the others, and its input box uses the limits the aircraft declare
        (``sensed.limits``), if any.

        ``corridor`` (optional): each aircraft's current corridor, a dict with ``entry
        (E,N,2)`` m, ``axis (E,N,2)`` unit vectors, ``length (E,N)`` m, ``width (E,N)`` m,
        and optionally the next entry gate centre ``next_entry (E,N,2)`` m and the next
        axis ``next_axis (E,N,2)`` (on the last corridor the goal and its heading; without
        them the exit gate centre and the axis). The ``route`` and ``turn_aware`` barriers
        predict every aircraft along it (:func:`aircraft_routes`; a neighbour's as
        declared); without it, in straight flight. :func:`layered_atm.stack.apply_filter`
        passes it.
        With ``corridor_walls=True`` an aircraft inside its corridor (between the gate lines,
        inside the walls) gets the two wall rows; without ``corridor`` (or with walls off)
        there are none. Inactive aircraft are ignored as neighbours and their command is
        returned unchanged. Info arrays are ``(E, N)`` (``nominal``/``certified`` are
        ``(E, N, 2)``).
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
        r2 = self.config.sensing_range_m**2
        limits = None if sensed is None else sensed.flat_limits(flat)
        walls = None
        geo = None
        if corridor is not None:
            geo = _corridor_geometry(corridor, (E, N)).reshape(-1, GEO_DIM)
        if geo is not None and self.wall_model is not None:
            walls = self._wall_inputs(own, geo[flat])
        routes = None
        if self.model.route_dim:
            others = state if sensed is None else np.asarray(sensed.others, dtype=np.float64)
            routes = np.zeros((E * N, ROUTE_DIM))
            if geo is not None:
                routes = aircraft_routes(others.reshape(-1, 4), geo)
        if self._culls:
            pairs: _PairList | CulledPairs | _WithCoasted = CulledPairs(
                state, active, r2, sensed, self.config.responsibility, self.params, routes
            )
        else:
            own_idx, z, nb = perceived_pairs(state, active, r2, sensed)
            if routes is not None:
                z = np.concatenate((z, routes[flat][own_idx], routes[nb]), axis=1)
            pairs = _PairList(own_idx, z, self._shares(nb, sensed))
        if sensed is not None and sensed.recent is not None:
            c_own, c_z, c_nb, c_age = coasted_pairs(state, active, r2, sensed)
            if c_own.size:
                if routes is not None:
                    c_routes = np.zeros((c_own.size, ROUTE_DIM))
                    if geo is not None:
                        c_routes = aircraft_routes(c_z[:, 4:8], geo[c_nb])
                    c_z = np.concatenate((c_z, routes[flat][c_own], c_routes), axis=1)
                pairs = _WithCoasted(pairs, c_own, c_z, self._shares(c_nb, sensed), c_age)
        safe_c, info_c = self._filter_with(
            own, nominal.reshape(-1, 2)[flat], vmax.ravel()[flat], pairs, walls, limits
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
    def _shares(self, nb: np.ndarray, sensed: SensedWorld | None) -> np.ndarray:
        """Each pair's responsibility toward its neighbour ``nb`` (flat indices): 1 toward
        a flagged one, else ``responsibility``."""
        share = np.full(nb.size, self.config.responsibility)
        if sensed is not None and sensed.flagged is not None:
            share = np.where(np.asarray(sensed.flagged, dtype=bool).ravel()[nb], 1.0, share)
        return share

    def _pair_terms(self, z: np.ndarray, age: np.ndarray | None) -> np.ndarray:
        """The barrier terms of the pairs ``z``, each coasted pair (``age`` > 0) with its
        widened separation (module docstring, "Coasted neighbours")."""
        if age is None:
            return self.model.evaluate_pairs(z, self.params)
        out = np.empty((z.shape[0], len(PAIR_OUT)))
        for k in np.unique(age):
            sel = age == k
            prm = self.params if k == 0 else self.config.barrier_params(int(k))
            out[sel] = self.model.evaluate_pairs(z[sel], prm)
        return out

    def _vmax(self, v_max_mps: Any, shape: tuple[int, ...]) -> np.ndarray:
        if v_max_mps is None:
            return np.full(shape, self.config.dynamics.v_max_mps)
        v = np.broadcast_to(np.asarray(v_max_mps, dtype=np.float64), shape)
        if not np.isfinite(v).all() or np.any(v < self.config.dynamics.v_min_mps):
            raise ConfigError("v_max_mps must be finite and >= dynamics v_min")
        return np.array(v)

    def _wall_inputs(self, own: np.ndarray, geo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        geo = geo[:, :6]
        """Aircraft inside their corridor (0 <= s <= L, |d| <= w/2) and their wall inputs
        ``(own index (Q,), z (Q, 12))`` (u_bar columns filled per pass)."""
        ok = np.isfinite(geo).all(axis=1) & (geo[:, 5] > 0)
        rel = own[:, :2] - np.where(ok[:, None], geo[:, 0:2], 0.0)
        s = rel[:, 0] * geo[:, 2] + rel[:, 1] * geo[:, 3]
        d = rel[:, 1] * geo[:, 2] - rel[:, 0] * geo[:, 3]
        with np.errstate(invalid="ignore"):
            inside = ok & (s >= 0) & (s <= geo[:, 4]) & (np.abs(d) <= 0.5 * geo[:, 5])
        idx = np.flatnonzero(inside).astype(np.int64)
        z = np.zeros((idx.size, 12))
        z[:, 0:4] = own[idx]
        z[:, 4:10] = geo[idx]
        return idx, z

    def _wall_terms(
        self, walls: tuple[np.ndarray, np.ndarray], u_bar: np.ndarray, sel: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Wall rows at u_bar as pair-like terms: own index (2Q,), terms (2Q, 5) = (h, c0,
        Delta, g)."""
        idx, z = walls
        if sel is not None:
            idx, z = idx[sel], z[sel]
        z[:, 10:12] = u_bar[idx]
        terms = self.wall_model.evaluate(z, self.wall_params).reshape(-1, 5)
        return np.repeat(idx, 2), terms

    def _passes(self, own, nominal, lo, hi, u_bar, pairs, walls=None):
        """SQP passes (module docstring): in each, the pair (and wall) terms at u_bar of the
        aircraft still moving, the rows of :func:`safety.constraint_rows.build_rows` and
        their QPs, solved by :func:`safety.qp.solve_pass` (``solver="fast"``) or the
        cvxpy reference (:meth:`_reference_pass`). ``pairs`` gives each pass its pairs
        (:class:`_PairList`, or :class:`~safety.pair_cull.CulledPairs`: those whose rows
        may remain). Returns (u, s, status, active, n_rows, h_min, wall_h)."""
        cfg = self.config
        B = own.shape[0]
        u = u_bar.copy()
        s = np.zeros(B)
        s_air = np.zeros(B)
        status = np.full(B, STATUS_NOMINAL, dtype=np.int64)
        active = np.zeros(B, dtype=np.int64)
        n_rows = np.zeros(B, dtype=np.int64)
        h_min = np.full(B, np.inf)
        wall_h = np.full(B, np.inf)
        sw = np.sqrt(cfg.weights)
        work = np.arange(B, dtype=np.int64)  # aircraft (re)linearised in this pass
        in_work = np.ones(B, dtype=bool)
        wsel = np.arange(walls[0].size) if walls is not None else np.zeros(0, dtype=np.int64)
        for it in range(cfg.sqp_iterations):
            if work.size == 0:
                break
            pair_own, z, pair_share, pair_h_min, n_sensed, age = pairs.at(u_bar, lo, hi, in_work)
            if it == 0 and pair_h_min is not None:
                h_min = pair_h_min
            if n_sensed + wsel.size == 0:
                break
            z[:, 8:10] = u_bar[pair_own]
            terms = self._pair_terms(z, age)
            if it == 0 and pair_h_min is None:
                np.minimum.at(h_min, pair_own, terms[:, 0])
            elif it == 0 and age is not None:  # the coasted pairs are not in pair_h_min
                np.minimum.at(h_min, pair_own[age > 0], terms[age > 0, 0])
            row_own = pair_own
            share = pair_share
            level = np.zeros(pair_own.size, dtype=np.int64)
            if wsel.size:
                w_own, w_terms = self._wall_terms(walls, u_bar, wsel)
                if it == 0:
                    np.minimum.at(wall_h, w_own, w_terms[:, 0])
                row_own = np.concatenate((pair_own, w_own))
                terms = np.concatenate((terms, w_terms))
                share = np.concatenate((share, np.ones(w_own.size)))
                level = np.concatenate((level, np.ones(w_own.size, dtype=np.int64)))
                order = np.argsort(row_own, kind="stable")
                row_own, terms, share, level = (
                    row_own[order],
                    terms[order],
                    share[order],
                    level[order],
                )
            ptr = np.searchsorted(row_own, np.arange(B + 1))
            G, lb, row_level, mask, nr = build_rows(
                work, ptr, terms, share, level, u_bar, lo, hi, cfg.max_rows
            )
            if it == 0:
                n_rows[work] = nr
            if cfg.solver == "fast":
                moved = solve_pass(
                    work,
                    G,
                    lb,
                    row_level,
                    mask,
                    lo,
                    hi,
                    nominal,
                    sw,
                    cfg.slack_linear,
                    cfg.slack_quadratic,
                    it == 0,
                    u,
                    s,
                    s_air,
                    status,
                    active,
                )
            else:
                moved = self._reference_pass(
                    work, G, lb, row_level, mask, lo, hi, nominal, it == 0, u, s, s_air, status,
                    active,
                )  # fmt: skip
            work = work[moved]
            u_bar[work] = u[work]
            in_work = np.zeros(B, dtype=bool)
            in_work[work] = True
            if wsel.size:
                wsel = wsel[in_work[walls[0][wsel]]]
        return u, s, s_air, status, active, n_rows, h_min, wall_h

    def _reference_pass(
        self,
        work: np.ndarray,
        G: np.ndarray,
        lb: np.ndarray,
        level: np.ndarray,
        mask: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        nominal: np.ndarray,
        first: bool,
        u: np.ndarray,
        s: np.ndarray,
        s_air: np.ndarray,
        status: np.ndarray,
        active: np.ndarray,
    ) -> np.ndarray:
        """:func:`safety.qp.solve_pass` with the cvxpy reference solver: the same two
        stages (:mod:`safety.qp`, "Priority"), arguments, update of the iterate and return
        value (the weights from the config)."""
        cfg = self.config
        if self._reference is None:
            # loaded only when asked for: cvxpy takes about 1 s to import
            from safety.qp_reference import ReferenceSolver

            self._reference = ReferenceSolver(cfg.weights, cfg.slack_linear, cfg.slack_quadratic)

        def batch(lb_k: np.ndarray, mask_k: np.ndarray, rows: np.ndarray, soft=None) -> QPBatch:
            b = work[rows]
            return QPBatch(
                G[rows], lb_k[rows], mask_k[rows], lo[b], hi[b], nominal[b], cfg.weights,
                cfg.slack_linear, cfg.slack_quadratic, soft,
            )  # fmt: skip

        everyone = np.arange(work.size)
        sep, air = mask & (level == 0), mask & (level != 0)
        sol = self._reference.solve(batch(lb, sep, everyone))
        su, ss, st = sol.u, sol.s, sol.status.copy()
        sa = np.zeros(work.size)
        g_u = np.einsum("wkj,wj->wk", G, su)
        two = np.flatnonzero((air & (g_u < lb - FEAS_TOL)).any(axis=1))
        if two.size:
            lb2 = np.where(level == 0, lb - ss[:, None], lb)
            sol2 = self._reference.solve(batch(lb2, mask, two, air[two]))
            ok = sol2.status != STATUS_FALLBACK
            rows = two[ok]
            su[rows], sa[rows] = sol2.u[ok], sol2.s[ok]
            st[rows] = np.where(
                (st[rows] == STATUS_NOMINAL) & (sol2.status[ok] != STATUS_NOMINAL),
                STATUS_SOLVED,
                st[rows],
            )
            bad = two[~ok]
            sa[bad] = np.maximum(np.where(air[bad], lb[bad] - g_u[bad], 0.0).max(axis=1), 0.0)
        g_u = np.einsum("wkj,wj->wk", G, su) + np.where(level == 0, ss[:, None], sa[:, None])
        act = ((np.abs(g_u - lb) <= 1e-6 * (1.0 + np.abs(lb))) & mask).sum(axis=1)
        moved = st != STATUS_NOMINAL
        upd = np.ones(work.size, dtype=bool) if first else moved
        wu = work[upd]
        u[wu], s[wu], s_air[wu], status[wu], active[wu] = (
            su[upd],
            ss[upd],
            sa[upd],
            st[upd],
            act[upd],
        )
        return moved

    def _evade(
        self,
        own: np.ndarray,
        u: np.ndarray,
        status: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        pairs: _PairList | CulledPairs,
    ) -> None:
        """Brake and turn away (module docstring) where the QP needed slack and ``u``
        fails the ``evade_trigger`` test toward a neighbour (every pair of ``pairs``, at
        its responsibility); ``u`` and ``status`` are updated in place."""
        slack = (status == STATUS_SLACK) | (status == STATUS_FALLBACK)
        if not slack.any():
            return
        oi, z, pair_share, age = pairs.all_of(slack)
        if oi.size == 0:
            return
        z[:, 8:10] = u[oi]
        nb = z[:, 4:8]
        out = self._pair_terms(z, age)
        cfg = self.config
        delta, c0, h = out[:, 2], out[:, 1], out[:, 0]
        fails = delta + pair_share * c0 < -cfg.fallback_tol
        if cfg.evade_trigger == "safe_set":
            fails &= delta + pair_share * (c0 + (1.0 - cfg.gamma) * h) < -cfg.fallback_tol
        if not fails.any():
            return
        evading = np.zeros(own.shape[0], dtype=bool)
        evading[oi[fails]] = True
        if cfg.predictive_evasion:
            if age is None:
                sep = np.full(oi.size, cfg.barrier_separation_m)
            else:
                ages, where = np.unique(age, return_inverse=True)
                sep = np.array([cfg.coasted_separation_m(int(a)) for a in ages])[where]
            self._choose_evasion(own, u, status, lo, hi, evading, oi, nb, sep)
            return
        # bearing: away from the most critical neighbour (lowest h)
        mine = np.flatnonzero(evading[oi])
        mine = mine[np.lexsort((out[mine, 0], oi[mine]))]
        first = mine[np.r_[True, oi[mine][1:] != oi[mine][:-1]]]
        b = oi[first]
        rel = nb[first, :2] - own[b, :2]
        beta = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - own[b, 2])
        u[b, 0] = np.where(beta >= -DEAD_AHEAD_RAD, lo[b, 0], hi[b, 0])
        u[b, 1] = lo[b, 1]
        status[b] = STATUS_EVADE

    def _choose_evasion(
        self,
        own: np.ndarray,
        u: np.ndarray,
        status: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        evading: np.ndarray,
        oi: np.ndarray,
        nb: np.ndarray,
        sep: np.ndarray,
    ) -> None:
        """The predictive evasion (module docstring, "Infeasible separation") of the
        ``evading`` aircraft, from their pairs (own aircraft ``oi``, neighbour states
        ``nb``); ``u`` and ``status`` are updated in place."""
        cfg = self.config
        dyn = cfg.dynamics
        b = np.flatnonzero(evading)
        row = np.full(own.shape[0], -1)
        row[b] = np.arange(b.size)
        keep = evading[oi]
        po, pn = row[oi[keep]], nb[keep]
        hold = np.clip(0.0, lo[b, 1], hi[b, 1])
        omega = np.stack((lo[b, 0], np.zeros(b.size), hi[b, 0]) * 2, axis=1)  # (B, 6)
        accel = np.stack((lo[b, 1],) * 3 + (hold,) * 3, axis=1)
        n_c = omega.shape[1]
        x = np.repeat(own[b], n_c, axis=0)
        act = np.column_stack((omega.ravel(), accel.ravel()))
        no_ceiling = np.full(x.shape[0], np.inf)
        vel = pn[:, 3:4] * np.column_stack((np.cos(pn[:, 2]), np.sin(pn[:, 2])))
        own_xy = np.empty((self.evade_steps, b.size, n_c, 2))
        for k in range(self.evade_steps):
            x = step_dynamics(x, act, dyn, no_ceiling)
            own_xy[k] = x[:, :2].reshape(b.size, n_c, 2)
        m, intrusion = evasion_scores(own_xy, own[b], po, pn, vel, sep[keep], dyn.dt_s)
        score = np.where(intrusion > 0, -np.sqrt(intrusion), m)
        braking = score[:, :3].max(axis=1)
        pick = np.argmax(score[:, :3], axis=1)
        pick[score[:, 0] >= braking - cfg.evade_tie_m] = 0  # the right turn
        holding = score[:, 3:].max(axis=1) > braking + cfg.evade_tie_m
        pick[holding] = 3 + np.argmax(score[holding, 3:], axis=1)
        rows = np.arange(b.size)
        u[b, 0] = omega[rows, pick]
        u[b, 1] = accel[rows, pick]
        status[b] = STATUS_EVADE

    def _filter_pairs(
        self,
        own: np.ndarray,
        nominal: np.ndarray,
        vmax: np.ndarray,
        own_idx: np.ndarray,
        nb_states: np.ndarray,
        z: np.ndarray | None = None,
        walls: tuple[np.ndarray, np.ndarray] | None = None,
        limits: np.ndarray | None = None,
        pair_share: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Filter B aircraft from their directed pairs (own_idx (P,), nb_states (P,4));
        ``z (P, pair_in)``, if given, already holds (own state, neighbour state, -, and for
        a route barrier the two routes) per pair;
        ``walls`` = (aircraft index (Q,), wall inputs (Q,12)) of :meth:`_wall_inputs`;
        ``limits (B, 3)``: declared per-aircraft actuator limits (:func:`input_box`);
        ``pair_share (P,)``: each pair's responsibility (default ``responsibility``)."""
        if pair_share is None:
            pair_share = np.full(own_idx.size, self.config.responsibility)
        if z is None or (own_idx.size and np.any(own_idx[1:] < own_idx[:-1])):
            order = np.argsort(own_idx, kind="stable")
            own_idx = own_idx[order]
            pair_share = pair_share[order]
            zz = np.zeros((own_idx.size, self.model.pair_in))
            zz[:, 0:4] = own[own_idx]
            zz[:, 4:8] = nb_states[order]
            if z is not None:
                zz[:, 10:] = z[order, 10:]
            z = zz
        pairs = _PairList(own_idx.astype(np.int64, copy=False), z, pair_share)
        return self._filter_with(own, nominal, vmax, pairs, walls, limits)

    def _filter_with(
        self,
        own: np.ndarray,
        nominal: np.ndarray,
        vmax: np.ndarray,
        pairs: _PairList | CulledPairs,
        walls: tuple[np.ndarray, np.ndarray] | None,
        limits: np.ndarray | None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Filter B aircraft with the neighbour pairs of ``pairs``."""
        cfg = self.config
        lo, hi = input_box(own, cfg.dynamics, vmax, limits)
        u_bar = np.clip(nominal, lo, hi)
        u, s, s_air, status, active, n_rows, h_min, wall_h = self._passes(
            own, nominal, lo, hi, u_bar, pairs, walls
        )
        u = np.where(np.isfinite(u), u, np.clip(nominal, lo, hi))  # never NaN
        self._evade(own, u, status, lo, hi, pairs)
        d_omega = u[:, 0] - nominal[:, 0]
        d_a = u[:, 1] - nominal[:, 1]
        change = command_change(d_omega, d_a, cfg.dynamics)
        info = {
            "intervened": change > cfg.intervention_tol,
            "intervened_any": change > ANY_CHANGE,
            "delta_omega": d_omega,
            "delta_a": d_a,
            "active_constraints": active,
            "rows": n_rows,
            "slack": s,
            "airspace_slack": s_air,
            "infeasible": (status == STATUS_SLACK) | (status == STATUS_EVADE),
            "status": status,
            "h_min": h_min,
            "wall_h_min": wall_h,
            "nominal": nominal.copy(),
            "certified": u.copy(),
        }
        return u, info


class _PairList:
    """A fixed list of directed pairs, grouped by own aircraft: ``own_idx (P,)``, ``z (P,
    pair_in)`` (own state, neighbour state, -, routes) and ``share (P,)`` (each pair's
    responsibility); each pass takes the pairs of the aircraft still moving."""

    def __init__(self, own_idx: np.ndarray, z: np.ndarray, share: np.ndarray) -> None:
        self.own_idx, self.z, self.share = own_idx, z, share

    def at(
        self, u_bar: np.ndarray, lo: np.ndarray, hi: np.ndarray, select: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, None, int, None]:
        """``(own_idx, z, share, None, n, None)`` of the ``select``-ed aircraft's ``n``
        pairs (no h_min: the filter takes it from the terms; no coasted pairs)."""
        own_idx, z, share, _ = self.all_of(select)
        return own_idx, z, share, None, own_idx.size, None

    def all_of(self, select: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, None]:
        keep = select[self.own_idx]
        return self.own_idx[keep], self.z[keep], self.share[keep], None


class _WithCoasted:
    """The pairs of ``base`` and the coasted pairs (own_idx, z, share, age ``(Q,)`` >= 1;
    module docstring, "Coasted neighbours"), merged per own aircraft (the base pairs
    first) with each pair's age (0: received this step)."""

    def __init__(
        self,
        base: _PairList | CulledPairs,
        own_idx: np.ndarray,
        z: np.ndarray,
        share: np.ndarray,
        age: np.ndarray,
    ) -> None:
        self.base = base
        self.coasted = _PairList(own_idx, z, share)
        self.age = age

    def at(
        self, u_bar: np.ndarray, lo: np.ndarray, hi: np.ndarray, select: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, int, np.ndarray]:
        """The base pairs of :meth:`CulledPairs.at` or :meth:`_PairList.at` and every
        coasted pair of the ``select``-ed aircraft (h_min over the base pairs)."""
        own_idx, z, share, h_min, n, _ = self.base.at(u_bar, lo, hi, select)
        merged = self._merged(own_idx, z, share, select)
        return merged[0], merged[1], merged[2], h_min, n + merged[4], merged[3]

    def all_of(self, select: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        own_idx, z, share, _ = self.base.all_of(select)
        return self._merged(own_idx, z, share, select)[:4]

    def _merged(self, own_idx, z, share, select):  # noqa: ANN001, ANN202
        keep = select[self.coasted.own_idx]
        c = self.coasted
        o = np.concatenate((own_idx, c.own_idx[keep]))
        order = np.argsort(o, kind="stable")
        age = np.concatenate((np.zeros(own_idx.size, dtype=np.int64), self.age[keep]))
        zz = np.concatenate((z, c.z[keep]))
        ss = np.concatenate((share, c.share[keep]))
        return o[order], zz[order], ss[order], age[order], int(keep.sum())


def command_change(d_omega: np.ndarray, d_a: np.ndarray, dyn: DynamicsConfig) -> np.ndarray:
    """Size of a command change as a share of the actuator ranges:
    max(|d omega| / omega_max, |d a| / (a_max - a_min))."""
    return np.maximum(
        np.abs(d_omega) / dyn.omega_max_radps, np.abs(d_a) / (dyn.a_max_mps2 - dyn.a_min_mps2)
    )


GEO_DIM = 10
"""Corridor geometry per aircraft: entry (2), axis (2), length, width, next entry (2),
next axis (2)."""


def aircraft_routes(state: np.ndarray, geo: np.ndarray) -> np.ndarray:
    """The routes ``(B, ROUTE_DIM)`` (:data:`safety.barriers.ROUTE_DIM`) of aircraft at
    ``state (B, 4)`` on corridors ``geo (B, GEO_DIM)``: flag 1 (it follows its route)
    where the geometry is finite unless it is between the gate lines and outside the
    walls (0: predicted in straight flight)."""
    ok = np.isfinite(geo).all(axis=1) & (geo[:, 5] > 0)
    g = np.where(ok[:, None], geo, 0.0)
    rel = state[:, :2] - g[:, 0:2]
    s = rel[:, 0] * g[:, 2] + rel[:, 1] * g[:, 3]
    d = rel[:, 1] * g[:, 2] - rel[:, 0] * g[:, 3]
    astray = (s >= 0) & (s <= g[:, 4]) & (np.abs(d) > 0.5 * g[:, 5])
    out = np.empty((state.shape[0], 10))
    out[:, 0] = ok & ~astray
    out[:, 1:6] = g[:, 0:5]
    out[:, 6:10] = g[:, 6:10]
    return out


def _corridor_geometry(corridor: dict[str, np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    """Stack the corridor dict into ``shape + (GEO_DIM,)``: entry (2), axis (2), length,
    width, next entry (2), next axis (2) (without them: the exit gate centre, the axis)."""
    keys = set(corridor) if isinstance(corridor, dict) else set()
    base = {"entry", "axis", "length", "width"}
    if not base <= keys or not keys <= base | {"next_entry", "next_axis"}:
        raise ConfigError(
            "corridor must be a dict with keys entry, axis, length, width "
            "(and optionally next_entry, next_axis)"
        )
    geo = np.empty(shape + (GEO_DIM,))
    for key, sl, tail in (
        ("entry", slice(0, 2), (2,)),
        ("axis", slice(2, 4), (2,)),
        ("length", slice(4, 5), ()),
        ("width", slice(5, 6), ()),
        ("next_entry", slice(6, 8), (2,)),
        ("next_axis", slice(8, 10), (2,)),
    ):
        if key not in corridor:
            continue
        arr = np.asarray(corridor[key], dtype=np.float64)
        if arr.shape != shape + tail:
            raise ConfigError(f"corridor[{key!r}] has shape {arr.shape}; expected {shape + tail}")
        geo[..., sl] = arr.reshape(shape + (sl.stop - sl.start,))
    if "next_entry" not in corridor:
        geo[..., 6:8] = geo[..., 0:2] + geo[..., 4:5] * geo[..., 2:4]
    if "next_axis" not in corridor:
        geo[..., 8:10] = geo[..., 2:4]
    return geo
