"""Reward terms (paper Sec. IV-C.2) and the curriculum that weighs them.

Every term is computed unweighted per aircraft and step, then weighted; each is
logged under its own name (``reward/<term>``) so a curriculum can be read off a plot.
Terms (0 for inactive aircraft):

    approach       phase 1: velocity toward the entry gate centre / V_REF      in [-1, 1]
    progress       phase 2: velocity along the axis / V_REF; phase 3: toward the goal
    alignment      phase 2: (cos(heading - axis) - 1) - min((2 d_center / w)^2, 1)   <= 0
    boundary       phase 2 outside the corridor walls: -1
    phase_bonus    +1 for each correct transition (entered / exited through the gate)
    phase_penalty  -1 for a skipped, reversed, gate-missed or exit-missed transition
    goal           +1 on reaching the goal, only after traversing the last corridor
    goal_alignment on reaching the goal: cos(heading - goal heading) - 1          in [-2, 0]
    turn_speed     -(v - v_flyable)+ / V_REF: speed above the turn envelope      <= 0
    separation     -sum_j (1 - d_ij / d_r) (1 + closing_gain [closing_ij > 0]) over d_ij < d_r
    collision      -(number of aircraft closer than the minimum separation, exact in-step)
    time_penalty   -1 per step
    lateral        phases 1 and 2: -min(|d_center / w|, lateral_cap)                <= 0

A trainer that flies a safety filter in the loop adds one more term of its own,
``filter_correction`` (-the size of the filter's correction of the command as a share of
the actuator ranges, :func:`safety.cbf_filter.command_change`; weight
``RewardWeights.filter_correction``, 0 by default), after the simulator's total.

``time_penalty`` prices time itself: the progress terms pay per distance flown, so
without it flying slowly costs nothing but discounting. ``lateral`` keeps a gradient
back into the corridor where ``alignment`` has saturated at the wall; phase 1 is
included so that staying before the gate never pays; it is read off the observation
the step's action was taken from (its ``d_center`` entry, taken as float64, and its
``phase``, see :data:`layered_atm.observations.OBS`), not off the state after the step.
Both count the aircraft active during the step (those active in that observation).
Their weights default to 0, leaving the reward of the other terms as it is.

**Turn envelope.** The next turn is the one onto the next alignment gate (the point
``q`` and heading ``h`` of the observation's ``next_gate`` and ``next_heading``: before
the entry gate the current corridor's gate and axis, afterwards the next corridor's
gate and axis or the goal).
It starts at ``p0`` with heading ``h0``: inside a corridor at its exit with the axis
(the walls forbid turning earlier), elsewhere at the aircraft with its heading. A
circular arc from ``p0`` to ``q`` that turns ``h0`` into ``h`` has radius
``R = |q - p0| / (2 sin(phi / 2))``, ``phi`` the angle between ``h0`` and ``h``, and is
flyable at ``v <= omega_max R``. With ``D`` metres of straight flight left before the
turn (the distance to the exit inside a corridor, else 0) and braking at ``|a_min|``,
the fastest speed from which the turn is still flyable is
``v_flyable = max(sqrt((omega_max R)^2 + 2 |a_min| D), v_min)``: where even the minimum
speed cannot fly the turn, flying it at ``v_min`` costs nothing (the term penalizes
speed, not geometry).

Early training weighs corridor adherence and phase progression; the separation
penalty ramps up later and the collision penalty is raised to its final magnitude
last (:class:`CurriculumSchedule`); the other terms keep their final weight throughout.

**Total.** :func:`combine` adds ``weight x term`` in :data:`TERMS` order, except that
``time_penalty`` and ``lateral`` are first added to each other and their sum is added
last (as a trainer subtracting one per-step penalty from the other terms' reward does,
so the total is the same to the bit).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from layered_atm.corridor_frame import IN, POST, PRE, CorridorFrame, LegGeometry, PhaseEvents
from layered_atm.kernels import turn_envelope_kernel
from layered_atm.observations import OBS, V_REF_MPS, Ownship, TurnBounds

TERMS = (
    "approach",
    "progress",
    "alignment",
    "boundary",
    "phase_bonus",
    "phase_penalty",
    "goal",
    "goal_alignment",
    "turn_speed",
    "separation",
    "collision",
    "time_penalty",
    "lateral",
)
# the terms a trainer adds of its own (the simulator does not compute them)
TRAINER_TERMS = ("filter_correction",)
# the per-step penalties: summed with each other first, then added to the other terms
STEP_PENALTIES = ("time_penalty", "lateral")


@dataclass(frozen=True)
class RewardWeights:
    """Weight of each term (dimensionless)."""

    approach: float = 0.5
    progress: float = 1.0
    alignment: float = 0.5
    boundary: float = 2.0
    phase_bonus: float = 5.0
    phase_penalty: float = 10.0
    goal: float = 20.0
    goal_alignment: float = 10.0
    turn_speed: float = 0.0
    separation: float = 2.0
    collision: float = 20.0
    time_penalty: float = 0.0
    lateral: float = 0.0
    filter_correction: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class RewardConfig:
    """Reward settings besides the weights: the separation-penalty radius (the
    authors trained with 1000 ft), how much more closing encounters cost, and where the
    ``lateral`` term saturates (in corridor widths)."""

    separation_radius_km: float = 0.3
    closing_gain: float = 1.0
    lateral_cap: float = 5.0


def _ramp(progress: float, window: tuple[float, float]) -> float:
    lo, hi = window
    if hi <= lo:
        return float(progress >= lo)
    return float(np.clip((progress - lo) / (hi - lo), 0.0, 1.0))


@dataclass(frozen=True)
class CurriculumSchedule:
    """Reward weights as a function of training progress in [0, 1].

    All terms but two keep their final weight throughout; the separation
    weight ramps from ``separation_start_scale`` x final to final over
    ``separation_window``; the collision weight from ``collision_start_scale`` x
    final over ``collision_window`` (later).
    """

    final: RewardWeights = field(default_factory=RewardWeights)
    separation_window: tuple[float, float] = (0.15, 0.5)
    separation_start_scale: float = 0.0
    collision_window: tuple[float, float] = (0.4, 0.8)
    collision_start_scale: float = 0.1

    def weights_at(self, progress: float) -> RewardWeights:
        rs = _ramp(progress, self.separation_window)
        rc = _ramp(progress, self.collision_window)
        sep = self.final.separation * (
            self.separation_start_scale + (1 - self.separation_start_scale) * rs
        )
        col = self.final.collision * (
            self.collision_start_scale + (1 - self.collision_start_scale) * rc
        )
        return dataclasses.replace(self.final, separation=sep, collision=col)

    @classmethod
    def constant(cls, weights: RewardWeights | None = None) -> CurriculumSchedule:
        """No curriculum: final weights from the start (for ablations)."""
        return cls(
            final=weights or RewardWeights(),
            separation_window=(0.0, 0.0),
            separation_start_scale=1.0,
            collision_window=(0.0, 0.0),
            collision_start_scale=1.0,
        )


def reward_terms(
    own: Ownship,
    leg: LegGeometry,
    frame: CorridorFrame,
    events: PhaseEvents,
    reached_goal: np.ndarray,
    separation_severity: np.ndarray,
    n_collisions: np.ndarray,
    bounds: TurnBounds,
    acted_on: np.ndarray,
    config: RewardConfig,
) -> dict[str, np.ndarray]:
    """Unweighted reward terms, each of the batch shape of ``own`` (``(E, N)``), in
    :data:`TERMS` order, of a step that ``own.active`` aircraft flew from the
    observation vector ``acted_on (E, N, 20)`` to their kinematics ``own``, on the leg
    ``leg`` with corridor frame ``frame`` and phase transitions ``events``.
    ``reached_goal`` marks the aircraft that reached their goal in the step;
    ``separation_severity`` and ``n_collisions`` come from
    :func:`layered_atm.kernels.pair_kernel` (the pairwise sums in the module docstring);
    ``bounds`` are the dynamics bounds of the turn envelope; of ``config``, only
    ``lateral_cap`` is read here (the simulator passes the separation settings to the
    pair kernel)."""
    state, active = own.state, own.active
    entry, axis, goal, goal_heading = leg.entry, leg.axis, leg.goal, leg.goal_heading
    v = state[..., 3]
    c, s = own.cos, own.sin
    vx, vy = v * c, v * s
    phase = frame.phase

    def toward(px: np.ndarray, py: np.ndarray) -> np.ndarray:
        dx, dy = px - state[..., 0], py - state[..., 1]
        n = np.maximum(np.hypot(dx, dy), 1.0)
        return (vx * dx + vy * dy) / n / V_REF_MPS

    approach = np.where(phase == PRE, toward(entry[..., 0], entry[..., 1]), 0.0)
    along = (vx * axis[..., 0] + vy * axis[..., 1]) / V_REF_MPS
    progress = np.where(
        phase == IN, along, np.where(phase == POST, toward(goal[..., 0], goal[..., 1]), 0.0)
    )
    cos_rel = c * axis[..., 0] + s * axis[..., 1]
    off_center = np.minimum((2.0 * frame.d_center / leg.width) ** 2, 1.0)
    alignment = np.where(phase == IN, cos_rel - 1.0 - off_center, 0.0)
    boundary = -((phase == IN) & ~frame.inside).astype(np.float64)
    phase_bonus = (events.entered | (events.exited & ~events.exit_missed)).astype(np.float64)
    phase_penalty = -(
        events.skipped | events.reversed | events.gate_missed | events.exit_missed
    ).astype(np.float64)
    cos_goal = c * goal_heading[..., 0] + s * goal_heading[..., 1]
    goal_alignment = np.where(reached_goal, cos_goal - 1.0, 0.0)
    flat, vec2 = (lambda a: a.reshape(1, -1)), (lambda a: a.reshape(1, -1, a.shape[-1]))
    v_fly = turn_envelope_kernel(
        vec2(state),
        flat(c),
        flat(s),
        flat(phase),
        vec2(entry),
        vec2(axis),
        flat(leg.length),
        vec2(goal),
        vec2(goal_heading),
        flat(frame.d_exit),
        bounds.omega_max_radps,
        bounds.brake_mps2,
        bounds.v_min_mps,
    ).reshape(v.shape)
    turn_speed = -np.maximum(v - v_fly, 0.0) / V_REF_MPS

    separation = -separation_severity
    collision = -n_collisions
    acted_phase = acted_on[..., OBS.phase]
    acted_d_center = np.abs(acted_on[..., OBS.d_center].astype(np.float64))
    lateral = -np.minimum(acted_d_center, config.lateral_cap)
    lateral = lateral * ((acted_phase == PRE) | (acted_phase == IN))
    terms = {
        "approach": approach,
        "progress": progress,
        "alignment": alignment,
        "boundary": boundary,
        "phase_bonus": phase_bonus,
        "phase_penalty": phase_penalty,
        "goal": reached_goal.astype(np.float64),
        "goal_alignment": goal_alignment,
        "turn_speed": turn_speed,
        "separation": separation,
        "collision": collision,
        "time_penalty": -np.ones_like(v),
        "lateral": lateral,
    }
    # the event, goal and pairwise terms are already zero for inactive aircraft
    for k in (
        "approach",
        "progress",
        "alignment",
        "boundary",
        "turn_speed",
        "time_penalty",
        "lateral",
    ):
        terms[k] = terms[k] * active
    return terms


def flyable_speed(
    own: Ownship, leg: LegGeometry, frame: CorridorFrame, bounds: TurnBounds
) -> np.ndarray:
    """``v_flyable`` (m/s, of the batch shape of ``own``) of the turn envelope (module
    docstring): the fastest speed from which the turn onto the next alignment gate can
    still be flown. The numpy definition of
    :func:`layered_atm.kernels.turn_envelope_kernel`, which the simulator runs; reads
    ``own.state``, ``own.cos`` and ``own.sin`` only."""
    state, entry, axis, length = own.state, leg.entry, leg.axis, leg.length
    goal, goal_heading = leg.goal, leg.goal_heading
    pre, inside = frame.phase == PRE, frame.phase == IN
    ax, ay = axis[..., 0], axis[..., 1]
    # gate q and its heading h; turn start p0 and its heading h0 (componentwise: this
    # runs every step of every aircraft)
    qx = np.where(pre, entry[..., 0], goal[..., 0])
    qy = np.where(pre, entry[..., 1], goal[..., 1])
    hx = np.where(pre, ax, goal_heading[..., 0])
    hy = np.where(pre, ay, goal_heading[..., 1])
    p0x = np.where(inside, entry[..., 0] + length * ax, state[..., 0])
    p0y = np.where(inside, entry[..., 1] + length * ay, state[..., 1])
    h0x = np.where(inside, ax, own.cos)
    h0y = np.where(inside, ay, own.sin)
    chord = np.hypot(qx - p0x, qy - p0y)
    cos_phi = np.clip(h0x * hx + h0y * hy, -1.0, 1.0)
    half_sin = np.sqrt(0.5 * (1.0 - cos_phi))  # sin(phi / 2)
    radius = chord / np.maximum(2.0 * half_sin, 1e-9)
    straight = np.where(inside, frame.d_exit, 0.0)
    v = np.sqrt((bounds.omega_max_radps * radius) ** 2 + 2.0 * bounds.brake_mps2 * straight)
    return np.maximum(v, bounds.v_min_mps)


def combine(terms: dict[str, np.ndarray], weights: RewardWeights) -> np.ndarray:
    """Weighted sum of the terms, ``(E, N)``: the terms in their order, the
    :data:`STEP_PENALTIES` among them first summed with each other and added last
    (module docstring, **Total**)."""
    total = np.zeros_like(terms["progress"])
    penalty = np.zeros_like(total)
    for name, value in terms.items():
        if name in STEP_PENALTIES:
            penalty += getattr(weights, name) * value
        else:
            total += getattr(weights, name) * value
    return total + penalty
