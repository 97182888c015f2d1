"""Configuration dataclasses: dynamics profiles and environment settings.

User-facing fields carry their unit in the name (``_kt``, ``_km``, ``_s``, ``_deg``);
SI properties (``v_max_mps``, ...) are what the simulator uses internally.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from typing import Any

from layered_atm.actuation import ActuationConfig
from layered_atm.flow import FlowConfig
from layered_atm.noncooperative import NonCooperativeConfig
from layered_atm.perception import PerceptionConfig
from layered_atm.units import KM_TO_M, KT_TO_MPS
from layered_atm.validation import (
    ConfigError,
    require_choice,
    require_finite,
    require_positive,
    require_range,
)
from layered_atm.wind import WindConfig

DYNAMICS_PROFILES = ("paper", "authors_code")
SPAWN_MODES = ("metered", "queue")
ROUTE_ASSIGNMENTS = ("round_robin", "random")
SEPARATION_KM = 0.15  # the minimum separation; every layer's default reads it
SPAWN_LOOKAHEAD_S = 10.0
"""Default metered-entry look-ahead (s, :class:`EnvConfig`): a release is also held while
another aircraft is predicted to come within twice the separation of it within this
time. An aircraft released head-on to one 400 m away at v_min closes at about 60 m/s,
which a full-rate turn (about 4.4 deg/s under ``paper``) cannot resolve in the 7 s left;
10 s holds such releases and, on the paper's networks, no other (README, "Entries on
another route's path")."""
TRAFFIC_MODES = ("deterministic", "stochastic")


@dataclass(frozen=True)
class DynamicsConfig:
    """Planar fixed-wing kinematics limits (paper Table I by default).

    ``profile='paper'`` is Table I: |omega| <= 0.075 rad/s, a in [-1, 2] m/s^2.
    ``profile='authors_code'`` is what the paper's published runs simulated:
    |omega| <= 0.375 rad/s, a in [-5, 10] m/s^2. Explicit fields override the profile.
    """

    profile: str = "paper"
    v_min_kt: float = 60.0
    v_max_kt: float = 175.0
    a_min_mps2: float = -1.0
    a_max_mps2: float = 2.0
    omega_max_radps: float = 0.075
    dt_s: float = 1.0

    @classmethod
    def from_profile(cls, profile: str = "paper", **overrides: Any) -> DynamicsConfig:
        require_choice("dynamics.profile", profile, DYNAMICS_PROFILES)
        base: dict[str, Any] = {"profile": profile}
        if profile == "authors_code":
            base.update(a_min_mps2=-5.0, a_max_mps2=10.0, omega_max_radps=0.375)
        base.update(overrides)
        cfg = cls(**base)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        require_choice("dynamics.profile", self.profile, DYNAMICS_PROFILES)
        require_positive("dynamics.v_min_kt", self.v_min_kt)
        if require_finite("dynamics.v_max_kt", self.v_max_kt) <= self.v_min_kt:
            raise ConfigError("dynamics.v_max_kt must be greater than dynamics.v_min_kt")
        if require_finite("dynamics.a_min_mps2", self.a_min_mps2) >= 0:
            raise ConfigError("dynamics.a_min_mps2 must be < 0 (maximum deceleration)")
        require_positive("dynamics.a_max_mps2", self.a_max_mps2)
        require_positive("dynamics.omega_max_radps", self.omega_max_radps)
        require_positive("dynamics.dt_s", self.dt_s)

    @property
    def v_min_mps(self) -> float:
        return self.v_min_kt * KT_TO_MPS

    @property
    def v_max_mps(self) -> float:
        return self.v_max_kt * KT_TO_MPS


@dataclass(frozen=True)
class SingleCorridorRandomization:
    """Per-episode randomization of the single-corridor (training) network.

    Defaults follow the paper's training setup (Table I and the authors' runs);
    the dense variant used for training lowers ``spawn_gap_km_min`` and widens speeds.

    The goal lies ``goal_offset_km_min``-``goal_offset_km`` beyond the exit gate, at an
    angle of up to ``goal_angle_deg_max`` off the axis. Its *heading* (the direction the
    aircraft should fly on reaching it, observed and rewarded like the axis of a next
    corridor) is ``goal_heading_turn_ratio`` x that angle, plus up to
    ``goal_heading_jitter_deg``: a ratio of 2 is the geometry of a junction, whose gap
    bisects the turn from one corridor's axis to the next one's. The goal counts as
    reached only with the heading within ``goal_heading_tolerance_deg`` of the goal's
    (180: any heading), as an aircraft must arrive at a next corridor's gate aligned.

    With ``goal_gate`` the goal is a gate, like a next corridor's entry: it is reached on
    crossing the line through the goal point perpendicular to the goal heading, within
    ``goal_threshold_km`` of the point, instead of on entering the ``goal_threshold_km``
    circle. The heading (rewarded and observed) is then judged where a next corridor's
    walls would begin, not partway through the turn onto it.
    """

    length_km_min: float = 1.2
    length_km_max: float = 2.0
    orientation_deg_max: float = 180.0
    spawn_gap_km_min: float = 0.85
    spawn_gap_km_max: float = 1.7
    lateral_offset_km_max: float = 1.5
    heading_offset_deg_max: float = 30.0
    initial_speed_kt_min: float = 60.0
    initial_speed_kt_max: float = 60.0
    slow_share: float = 0.0
    slow_v_max_kt: float = 140.0
    first_gap_km: float = 0.6
    goal_offset_km: float = 1.25
    goal_offset_km_min: float = 1.25
    goal_angle_deg_max: float = 0.0
    goal_heading_turn_ratio: float = 0.0
    goal_heading_jitter_deg: float = 0.0
    goal_heading_tolerance_deg: float = 180.0
    goal_gate: bool = False

    def validate(self) -> None:
        p = "single."
        if not isinstance(self.goal_gate, bool):
            raise ConfigError(f"{p}goal_gate must be true or false, got {self.goal_gate!r}")
        for name in ("length_km_min", "spawn_gap_km_min", "first_gap_km"):
            require_positive(p + name, getattr(self, name))
        pairs = [
            ("length_km_min", "length_km_max"),
            ("spawn_gap_km_min", "spawn_gap_km_max"),
            ("initial_speed_kt_min", "initial_speed_kt_max"),
        ]
        for lo, hi in pairs:
            if require_finite(p + hi, getattr(self, hi)) < getattr(self, lo):
                raise ConfigError(f"{p}{hi} must be >= {p}{lo}")
        require_range(p + "orientation_deg_max", self.orientation_deg_max, 0.0, 180.0)
        require_range(p + "heading_offset_deg_max", self.heading_offset_deg_max, 0.0, 180.0)
        require_range(p + "goal_angle_deg_max", self.goal_angle_deg_max, 0.0, 90.0)
        require_positive(p + "lateral_offset_km_max", self.lateral_offset_km_max, allow_zero=True)
        require_range(p + "slow_share", self.slow_share, 0.0, 1.0)
        require_positive(p + "slow_v_max_kt", self.slow_v_max_kt)
        require_positive(p + "goal_offset_km_min", self.goal_offset_km_min)
        if require_finite(p + "goal_offset_km", self.goal_offset_km) < self.goal_offset_km_min:
            raise ConfigError(f"{p}goal_offset_km must be >= {p}goal_offset_km_min")
        require_range(p + "goal_heading_turn_ratio", self.goal_heading_turn_ratio, 0.0, 2.0)
        require_range(p + "goal_heading_jitter_deg", self.goal_heading_jitter_deg, 0.0, 90.0)
        require_range(p + "goal_heading_tolerance_deg", self.goal_heading_tolerance_deg, 1.0, 180.0)


@dataclass(frozen=True)
class TrafficConfig:
    """Per-episode randomness of the traffic on a fixed network (not the randomized
    ``single`` corridor, which always draws from :class:`SingleCorridorRandomization`).

    ``mode='deterministic'`` (the simulator's default) spawns every aircraft exactly as
    :class:`EnvConfig` describes: on the corridor axis, ``approach_km`` behind its entry
    gate, heading along the axis, at ``spawn_speed_kt``, the k-th aircraft of an entry
    point at ``k * metering_interval_s`` (entry points staggered in their order in the
    network file), routes round robin by aircraft index. Every other field is then unused,
    and an episode depends on its seed only through the random route assignment and the
    choice of the slow aircraft.

    ``mode='stochastic'`` (the evaluation harness's default) draws, per episode and after
    the route assignment and slow aircraft of the deterministic mode (so those stay what
    the same seed gives there), all uniformly and independently:

    * with round-robin route assignment, the order of the routes: the round-robin list
      (each route ``N / routes`` times, as deterministic) is shuffled over the aircraft,
      so the demand per route is unchanged but which route an entry releases first
      varies (``route_assignment='random'`` draws each aircraft's route instead);
    * the entry points' release order: a random permutation of the stagger of
      ``metering_interval_s / entries`` between entry points (metered spawn);
    * each release time (metered): its slot ``k * metering_interval_s`` + stagger, plus
      a jitter in ``[-metering_jitter_s, +metering_jitter_s]``, clipped at 0 and then
      delayed where needed so that consecutive releases at one entry point stay at least
      ``metering_min_gap_s`` apart (the mean rate stays one aircraft per entry point per
      ``metering_interval_s``; the simulator still holds a release while its spawn point
      is within twice the separation of another aircraft);
    * the spawn point: ``+-spawn_along_jitter_km`` along the corridor axis (positive:
      farther back) and ``+-spawn_lateral_jitter_km`` across it;
    * the initial heading: ``+-heading_jitter_deg`` off the corridor axis;
    * the initial speed: uniform on ``[spawn_speed_kt - speed_jitter_kt, spawn_speed_kt +
      speed_jitter_kt]`` intersected with the aircraft's flyable range ``[v_min, v_max]``.

    Defaults: the paper randomizes the initial positions and headings of its episodes
    (Sec. IV-C) and picks the slow aircraft at random (Table II), but gives no
    magnitudes for the evaluation; these keep the spawn well inside the training
    randomization (:class:`SingleCorridorRandomization`: up to 1.5 km laterally and 30
    deg off the axis, where the policy learnt to enter a corridor) and small against the
    1 km approach and the 15 s metering interval, so that the trials differ in their
    initial conditions while the demand (the fixed metering rate, the route shares) stays
    the paper's. The initial speed keeps the paper's 60 kt (``speed_jitter_kt = 0``).
    """

    mode: str = "deterministic"
    spawn_along_jitter_km: float = 0.25
    spawn_lateral_jitter_km: float = 0.25
    heading_jitter_deg: float = 15.0
    speed_jitter_kt: float = 0.0
    metering_jitter_s: float = 5.0
    metering_min_gap_s: float = 5.0

    @property
    def stochastic(self) -> bool:
        return self.mode == "stochastic"

    def validate(self) -> None:
        p = "traffic."
        require_choice(p + "mode", self.mode, TRAFFIC_MODES)
        for name in (
            "spawn_along_jitter_km",
            "spawn_lateral_jitter_km",
            "speed_jitter_kt",
            "metering_jitter_s",
            "metering_min_gap_s",
        ):
            require_positive(p + name, getattr(self, name), allow_zero=True)
        require_range(p + "heading_jitter_deg", self.heading_jitter_deg, 0.0, 90.0)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an episode besides the network geometry.

    ``traffic`` (:class:`TrafficConfig`) adds per-episode randomness to the spawns on a
    fixed network; its default mode, ``deterministic``, is the simulator's behaviour
    without it, bit for bit.

    The off-nominal world, each part off by default (and then exactly nominal):
    ``perception`` (:class:`~layered_atm.perception.PerceptionConfig`: sensing noise,
    bias, dropout, delay, navigation error), ``wind``
    (:class:`~layered_atm.wind.WindConfig`: mean wind and gusts), ``actuation``
    (:class:`~layered_atm.actuation.ActuationConfig`: command delay, degraded aircraft)
    and ``noncooperative`` (:class:`~layered_atm.noncooperative.NonCooperativeConfig`).

    ``flow`` (:class:`~layered_atm.flow.FlowConfig`) decides when an aircraft waiting at
    its entry point is released; its default, ``fixed``, is the metered schedule as it is.

    Metered spawn guard: an aircraft is released only where no active aircraft is within
    twice the separation of its spawn point; with ``spawn_lookahead_s`` > 0 (s) also only
    where none is predicted to come that close to it (both in straight flight, the
    released one from its spawn state) within that look-ahead (default
    :data:`SPAWN_LOOKAHEAD_S`, 10 s). 0: the distance check alone, the paper's rule.
    """

    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    separation_km: float = SEPARATION_KM
    goal_threshold_km: float = 0.35
    episode_s: float = 150.0
    spawn: str = "metered"
    metering_interval_s: float = 15.0
    spawn_speed_kt: float = 60.0
    spawn_lookahead_s: float = SPAWN_LOOKAHEAD_S
    approach_km: float = 1.0
    queue_gap_km: float = 1.2
    route_assignment: str = "round_robin"
    num_slow: int = 0
    slow_v_max_kt: float = 140.0
    max_neighbors: int = 6
    sensing_radius_km: float = 3.0
    single: SingleCorridorRandomization = field(default_factory=SingleCorridorRandomization)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    actuation: ActuationConfig = field(default_factory=ActuationConfig)
    noncooperative: NonCooperativeConfig = field(default_factory=NonCooperativeConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)

    def validate(self) -> None:
        self.dynamics.validate()
        require_positive("separation_km", self.separation_km)
        require_positive("goal_threshold_km", self.goal_threshold_km)
        require_positive("episode_s", self.episode_s)
        if self.episode_s < self.dynamics.dt_s:
            raise ConfigError("episode_s must be at least one time step (dynamics.dt_s)")
        require_choice("spawn", self.spawn, SPAWN_MODES)
        require_positive("metering_interval_s", self.metering_interval_s, allow_zero=True)
        require_range(
            "spawn_speed_kt", self.spawn_speed_kt, self.dynamics.v_min_kt, self.dynamics.v_max_kt
        )
        require_positive("spawn_lookahead_s", self.spawn_lookahead_s, allow_zero=True)
        require_positive("approach_km", self.approach_km)
        require_positive("queue_gap_km", self.queue_gap_km)
        require_choice("route_assignment", self.route_assignment, ROUTE_ASSIGNMENTS)
        if not isinstance(self.num_slow, int) or self.num_slow < 0:
            raise ConfigError(f"num_slow={self.num_slow!r} must be an integer >= 0")
        require_range(
            "slow_v_max_kt", self.slow_v_max_kt, self.dynamics.v_min_kt, self.dynamics.v_max_kt
        )
        if not isinstance(self.max_neighbors, int) or self.max_neighbors < 2:
            raise ConfigError(f"max_neighbors={self.max_neighbors!r} must be an integer >= 2")
        require_positive("sensing_radius_km", self.sensing_radius_km)
        self.single.validate()
        self.traffic.validate()
        self.flow.validate()
        if self.flow.mode != "fixed" and self.spawn != "metered":
            raise ConfigError(f"flow.mode={self.flow.mode!r} needs spawn='metered'")
        self.perception.validate(self.dynamics.dt_s)
        self.wind.validate()
        self.actuation.validate(self.dynamics.dt_s)
        self.noncooperative.validate(self.dynamics.dt_s)
        if self.traffic.stochastic:
            if self.traffic.spawn_along_jitter_km >= self.approach_km:
                raise ConfigError(
                    "traffic.spawn_along_jitter_km must be < approach_km (the "
                    "spawn point stays behind the entry gate)"
                )
            along2 = 2.0 * self.traffic.spawn_along_jitter_km
            if self.spawn == "queue" and along2 > self.queue_gap_km - self.separation_km:
                raise ConfigError(
                    "traffic.spawn_along_jitter_km must be <= (queue_gap_km - "
                    "separation_km) / 2 (queued aircraft start separated)"
                )

    @property
    def off_nominal(self) -> bool:
        """Whether any part of the off-nominal world is on."""
        return (
            self.perception.enabled
            or self.wind.enabled
            or self.actuation.enabled
            or self.noncooperative.enabled
        )

    @property
    def num_steps(self) -> int:
        return int(math.floor(self.episode_s / self.dynamics.dt_s + 1e-9))

    @property
    def separation_m(self) -> float:
        return self.separation_km * KM_TO_M

    def with_updates(self, **changes: Any) -> EnvConfig:
        cfg = replace(self, **changes)
        cfg.validate()
        return cfg

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        data = dict(data)
        dyn = DynamicsConfig(**data.pop("dynamics", {}))
        single = SingleCorridorRandomization(**data.pop("single", {}))
        traffic = TrafficConfig(**data.pop("traffic", {}))
        flow = FlowConfig(**data.pop("flow", {}))
        parts = {
            name: cls_(**data.pop(name, {}))
            for name, cls_ in (
                ("perception", PerceptionConfig),
                ("wind", WindConfig),
                ("actuation", ActuationConfig),
                ("noncooperative", NonCooperativeConfig),
            )
        }
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(
                f"unknown EnvConfig fields {sorted(unknown)}; allowed {sorted(known)}"
            )
        cfg = cls(dynamics=dyn, single=single, traffic=traffic, flow=flow, **parts, **data)
        cfg.validate()
        return cfg
