"""Per-aircraft observations (paper eq. 2) and the neighbour set for graph policies.

The observation vector (``OBS_DIM = 20`` numbers: the paper's 15 in its order, the
heading given as cos/sin to avoid the wrap at 180 degrees, then the next alignment
gate); :data:`OBS` names each entry (an index) or pair (a slice), e.g.
``vector[..., OBS.phase]``:

    name              entries
    heading_rel       0, 1    cos, sin of heading relative to the corridor axis (entry -> exit)
    speed             2       speed / V_REF                             (V_REF = 175 kt)
    goal              3, 4    goal position in the ego frame (km)
    neighbor1         5, 6    nearest neighbour position in the ego frame (km)
    neighbor2         7, 8    second nearest neighbour position in the ego frame (km)
    progress          9       s / L, progress along the corridor axis
    d_center          10      d_center / w, lateral deviation over width
    d_entrance        11      d_entrance / L, distance to the entry gate centre over length
    d_exit            12      d_exit / L, distance to the exit gate centre over length
    nearest_distance  13      nearest-neighbour distance (km)
    closing_rate      14      nearest-neighbour closing rate / V_REF (positive when closing)
    phase             15      phase 1 / 2 / 3
    next_heading      16, 17  cos, sin of the next heading to align with, relative to the
                              aircraft's own
    next_gate         18, 19  the point where it must be aligned (km, ego frame)

``next_heading`` and ``next_gate``: before the entry gate (phase 1), the current
corridor's axis, at its entry gate. From the gate line on: the goal's heading, at the
goal (the next corridor's axis at its entry gate; on the last leg the final goal's
heading, which on a network is the last corridor's axis). They make the turn onto the
current corridor and the turn onto the next one the same situation, so the skill
learnt on the single corridor's approach (slow down early enough for a sharp turn,
which the ``paper`` dynamics require) is the one a junction needs, seen while still
inside the corridor before it.

Missing neighbours (fewer than two other aircraft within ``sensing_radius_km``) are
reported at the sensing radius straight behind, with zero closing rate. Ego frame:
x along the aircraft's heading, y to its left. Every entry depends only on relative
positions and angles, so the vector is exactly invariant to rotating and translating
the world.

The neighbour set holds up to ``max_neighbors`` aircraft within the sensing radius,
nearest first, ``NEIGHBOR_DIM = 5`` features each: ego-frame relative position (km,
2), ego-frame relative velocity (/ V_REF, 2), distance (km); with a boolean mask.

Reflection. Mirroring the whole world (network and traffic) across a line maps each
aircraft's vector onto ``vector * MIRROR_SIGN`` and its neighbour features onto
``neighbors * NEIGHBOR_MIRROR_SIGN`` (every lateral ego-frame coordinate and every
relative heading changes sign; the turn envelope is unchanged), and its turn rate
omega onto -omega.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layered_atm import spatial_hash
from layered_atm.config import DynamicsConfig
from layered_atm.corridor_frame import PRE, CorridorFrame, LegGeometry
from layered_atm.kernels import neighbor_kernel, turn_envelope_kernel
from layered_atm.perception import SensedWorld
from layered_atm.units import KT_TO_MPS, M_TO_KM

OBS_DIM = 20
NEIGHBOR_DIM = 5


@dataclass(frozen=True)
class ObservationLayout:
    """Where each quantity sits in the observation vector (module docstring's table):
    an ``int`` indexes one entry, a ``slice`` a pair (x then y, or cos then sin), so
    ``vector[..., OBS.phase]`` has shape ``(E, N)`` and ``vector[..., OBS.goal]``
    ``(E, N, 2)``."""

    heading_rel: slice
    speed: int
    goal: slice
    neighbor1: slice
    neighbor2: slice
    progress: int
    d_center: int
    d_entrance: int
    d_exit: int
    nearest_distance: int
    closing_rate: int
    phase: int
    next_heading: slice
    next_gate: slice


OBS = ObservationLayout(
    heading_rel=slice(0, 2),
    speed=2,
    goal=slice(3, 5),
    neighbor1=slice(5, 7),
    neighbor2=slice(7, 9),
    progress=9,
    d_center=10,
    d_entrance=11,
    d_exit=12,
    nearest_distance=13,
    closing_rate=14,
    phase=15,
    next_heading=slice(16, 18),
    next_gate=slice(18, 20),
)
MIRROR_SIGN = np.array(
    [1, -1, 1, 1, -1, 1, -1, 1, -1, 1, -1, 1, 1, 1, 1, 1, 1, -1, 1, -1], dtype=np.float32
)
NEIGHBOR_MIRROR_SIGN = np.array([1, -1, 1, -1, 1], dtype=np.float32)
OBS_SPEC_VERSION = 2
V_REF_MPS = 175.0 * KT_TO_MPS
_FEATURE_SCALE = np.array([M_TO_KM, M_TO_KM, 1.0 / V_REF_MPS, 1.0 / V_REF_MPS, M_TO_KM])
# the vector entries the neighbour kernel writes, in its order (x, y of the nearest, x, y
# of the second nearest, nearest distance, closing rate)
_NEIGHBOR_ENTRIES = np.array(
    [
        *range(OBS_DIM)[OBS.neighbor1],
        *range(OBS_DIM)[OBS.neighbor2],
        OBS.nearest_distance,
        OBS.closing_rate,
    ],
    dtype=np.int64,
)


@dataclass
class Observation:
    """Batched observation of ``E`` episodes x ``N`` aircraft.

    ``vector (E, N, 20)`` and ``neighbors (E, N, K, 5)`` / ``neighbor_mask (E, N, K)`` are
    what a learned policy sees. The remaining fields are each aircraft's own state and
    current corridor (SI), used by the rule-based controller and the safety filter,
    which only ever combine an aircraft's own data with its observed neighbours.
    ``turn_envelope_mps (E, N)`` is the aircraft's turn envelope (m/s): the fastest speed
    from which the turn onto its next alignment gate can still be flown
    (:func:`layered_atm.rewards.flyable_speed`), from its own state and corridor only.
    """

    vector: np.ndarray
    neighbors: np.ndarray
    neighbor_mask: np.ndarray
    neighbor_index: np.ndarray
    state: np.ndarray
    active: np.ndarray
    v_max_mps: np.ndarray
    corridor_entry: np.ndarray
    corridor_axis: np.ndarray
    corridor_length: np.ndarray
    corridor_width: np.ndarray
    goal: np.ndarray
    goal_heading: np.ndarray
    last_leg: np.ndarray
    turn_envelope_mps: np.ndarray
    sensed: SensedWorld | None = None


@dataclass(frozen=True)
class Ownship:
    """Each aircraft's own kinematics, per aircraft of a batch ``(E, N)``: ``state
    (E, N, 4)`` x, y (m, world frame), heading (rad), speed (m/s); ``cos`` and ``sin``
    of the heading; ``active`` (bool) in the air and not yet done; ``v_max_mps`` its
    top speed (m/s)."""

    state: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    active: np.ndarray
    v_max_mps: np.ndarray


@dataclass(frozen=True)
class TurnBounds:
    """The dynamics bounds of the turn envelope (:mod:`layered_atm.rewards`): top turn
    rate ``omega_max_radps`` (rad/s), braking ``brake_mps2`` (``|a_min|``, m/s^2) and
    minimum speed ``v_min_mps`` (m/s)."""

    omega_max_radps: float
    brake_mps2: float
    v_min_mps: float

    @classmethod
    def of(cls, dynamics: DynamicsConfig) -> TurnBounds:
        """The bounds of a dynamics profile."""
        return cls(dynamics.omega_max_radps, -dynamics.a_min_mps2, dynamics.v_min_mps)


def _to_ego(dx: np.ndarray, dy: np.ndarray, c: np.ndarray, s: np.ndarray) -> tuple:
    return dx * c + dy * s, -dx * s + dy * c


def build_observation(
    own: Ownship,
    leg: LegGeometry,
    frame: CorridorFrame,
    max_neighbors: int,
    sensing_radius_m: float,
    bounds: TurnBounds,
    sensed: SensedWorld | None = None,
) -> Observation:
    """Assemble the observation of every aircraft from its own kinematics, its current
    leg and corridor frame (SI, world frame), with up to ``max_neighbors`` neighbours
    within ``sensing_radius_m`` (m): the others of ``sensed`` (visible, not dropped), or
    without it the true others (``own``)."""
    state = own.state
    E, N = state.shape[:2]
    x, y, th, v = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    c, s = own.cos, own.sin
    axis, length, goal = leg.axis, leg.length, leg.goal
    kin = np.stack([x, y, v * c, v * s], axis=-1)  # (E, N, 4) position and velocity
    far = sensing_radius_m
    fill = np.array([-far, 0.0, 0.0, 0.0, far])
    gx, gy = _to_ego(goal[..., 0] - x, goal[..., 1] - y, c, s)
    vec = np.empty((E, N, OBS_DIM), dtype=np.float32)
    vec[..., OBS.heading_rel] = np.stack(  # cos, sin (theta - theta_axis)
        [c * axis[..., 0] + s * axis[..., 1], s * axis[..., 0] - c * axis[..., 1]], axis=-1
    )
    vec[..., OBS.speed] = v / V_REF_MPS
    vec[..., OBS.goal] = np.stack([gx, gy], axis=-1) * M_TO_KM
    vec[..., OBS.progress] = frame.s / length
    vec[..., OBS.d_center] = frame.d_center / leg.width
    vec[..., OBS.d_entrance] = frame.d_entrance / length
    vec[..., OBS.d_exit] = frame.d_exit / length
    vec[..., OBS.phase] = frame.phase
    pre = (frame.phase == PRE)[..., None]
    target = np.where(pre, leg.entry, goal)
    hdg = np.where(pre, axis, leg.goal_heading)
    vec[..., OBS.next_heading] = np.stack(  # cos, sin (theta_next - theta)
        [c * hdg[..., 0] + s * hdg[..., 1], c * hdg[..., 1] - s * hdg[..., 0]], axis=-1
    )
    tx, ty = _to_ego(target[..., 0] - x, target[..., 1] - y, c, s)
    vec[..., OBS.next_gate] = np.stack([tx, ty], axis=-1) * M_TO_KM
    # the neighbour entries and the zeroing of inactive aircraft: in the kernel
    if sensed is None:
        others, visible, p = kin, own.active, 0.0
        key, step = np.zeros(E, dtype=np.uint64), np.zeros(E, dtype=np.int64)
    else:
        o = sensed.others
        others = np.stack(
            [o[..., 0], o[..., 1], o[..., 3] * np.cos(o[..., 2]), o[..., 3] * np.sin(o[..., 2])],
            axis=-1,
        )
        visible, key, step, p = sensed.visible, sensed.key, sensed.step, sensed.dropout
    neighbors, mask, order = neighbor_kernel(
        kin,
        others,
        th,
        own.active,
        visible,
        max_neighbors,
        far,
        fill,
        _FEATURE_SCALE,
        vec,
        _NEIGHBOR_ENTRIES,
        key,
        step,
        p,
        spatial_hash.GRID_MIN_AIRCRAFT,
    )
    return Observation(
        vector=vec,
        neighbors=neighbors,
        neighbor_mask=mask,
        neighbor_index=order,
        state=state,
        active=own.active,
        v_max_mps=own.v_max_mps,
        corridor_entry=leg.entry,
        corridor_axis=axis,
        corridor_length=length,
        corridor_width=leg.width,
        goal=goal,
        goal_heading=leg.goal_heading,
        last_leg=leg.last_leg,
        sensed=sensed,
        turn_envelope_mps=turn_envelope_kernel(
            state,
            c,
            s,
            frame.phase,
            leg.entry,
            axis,
            length,
            goal,
            leg.goal_heading,
            frame.d_exit,
            bounds.omega_max_radps,
            bounds.brake_mps2,
            bounds.v_min_mps,
        ),
    )
