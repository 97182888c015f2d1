"""One description of an evaluation: :class:`EvalConfig`, and its command-line flags.

``layered-atm eval`` parses its flags into an :class:`EvalConfig`; ``reproduce`` and every
ablation build theirs from a base with :func:`dataclasses.replace`. The flags are
declared once here (:data:`FLAGS`, :func:`add_eval_arguments`): a command adds the ones
it takes, with its own defaults where they differ.

Validation: every field's type and bounds (:func:`layered_atm.validation.check_fields`)
and the cross-field rules of :meth:`EvalConfig.validate`; messages name the flag
(``--trials 0 must be >= 1``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from layered_atm.actuation import ActuationConfig
from layered_atm.config import (
    DYNAMICS_PROFILES,
    ROUTE_ASSIGNMENTS,
    SPAWN_LOOKAHEAD_S,
    SPAWN_MODES,
    TRAFFIC_MODES,
)
from layered_atm.flow import ADMISSION_DEFAULTS, FLOW_MODES, FlowConfig
from layered_atm.noncooperative import NONCOOP_MODES, NonCooperativeConfig
from layered_atm.perception import PerceptionConfig
from layered_atm.validation import ConfigError, check_fields, require_choice, spec
from layered_atm.wind import WindConfig

FILTERS = ("cbf", "mvp", "none")
# the CBF filter's evasion rules and triggers (safety.cbf_filter.EVASIONS and
# EVADE_TRIGGERS; a test keeps them equal)
EVASIONS = ("bearing", "predictive", "auto")
EVADE_TRIGGERS = ("condition", "safe_set")
# the CBF filter's separation barriers (safety.barriers.BARRIERS; a test keeps them equal)
FILTER_BARRIERS = ("closest_approach", "hocbf_distance", "route", "turn_aware")
CONTROLLERS = ("marl", "rule")
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class EvalConfig:
    """Everything that defines an evaluation run (``layered-atm eval``).

    ``agents``: aircraft counts; ``trials`` per count (None: the paper's, 50 for 10-30
    aircraft and 10 for 40 or more); ``heterogeneous``: slow aircraft per episode, an
    integer K or a fraction of N in (0, 1); ``episode_s`` (None: per scenario and count,
    :func:`experiments.evaluate.default_episode_s`); ``traffic_mode`` (flag ``--traffic``):
    per-trial randomness of the spawns (:class:`layered_atm.config.TrafficConfig`;
    ``stochastic`` by default, so that trials differ; ``deterministic`` is every trial's
    traffic exactly as the simulator's default); ``controller`` None: the learned
    policy when its checkpoint is installed, else the rule-based controller; ``policy``
    None: the shipped policy trained for ``dynamics``; ``workers`` None: all cores;
    ``flow``: the flow layer that releases the metered aircraft
    (:class:`layered_atm.flow.FlowConfig` ``mode``; ``fixed`` is the paper's fixed
    metering rate); ``filter_barrier`` None: the CBF filter's default barrier
    for ``dynamics`` (:func:`safety.cbf_filter.default_barrier`: ``turn_aware`` under
    ``paper``, ``closest_approach`` under ``authors_code``).

    The off-nominal world (:data:`OFF_NOMINAL_FIELDS`, nominal by default;
    :func:`off_nominal_parts` maps them onto the simulator's configs): ``noise_m``,
    ``nav_noise_m``, ``dropout``, ``sensing_delay_s`` (:mod:`layered_atm.perception`),
    ``command_delay_s`` and ``fault`` with its degraded limits
    (:mod:`layered_atm.actuation`), ``wind_kt``, ``wind_from_deg``, ``gust_kt``
    (:mod:`layered_atm.wind`), ``noncoop``, ``noncoop_mode``, ``noncoop_start_s``
    (:mod:`layered_atm.noncooperative`).
    """

    scenario: str
    out: str
    agents: tuple[int, ...] = (10, 20, 30, 40)
    trials: int | None = spec(None, ge=1)
    filter: str = spec("cbf", choices=FILTERS)
    filter_walls: bool = False
    evasion: str | None = spec(None, choices=(None, *EVASIONS))
    evade_trigger: str | None = spec(None, choices=(None, *EVADE_TRIGGERS))
    filter_gamma: float | None = spec(None, gt=0, le=1)
    filter_barrier: str | None = spec(None, choices=(None, *FILTER_BARRIERS))
    controller: str | None = spec(None, choices=(None, *CONTROLLERS))
    policy: str | None = None
    heterogeneous: float = spec(0.0, ge=0)
    dynamics: str = spec("paper", choices=DYNAMICS_PROFILES)
    spawn: str = spec("metered", choices=SPAWN_MODES)
    spawn_lookahead_s: float = spec(SPAWN_LOOKAHEAD_S, ge=0)
    traffic_mode: str = spec("stochastic", choices=TRAFFIC_MODES)
    route_assignment: str = spec("round_robin", choices=ROUTE_ASSIGNMENTS)
    episode_s: float | None = spec(None, gt=0)
    seed: int = spec(0, ge=0)
    workers: int | None = spec(None, ge=1)
    backend: str = spec("local", choices=BACKENDS)
    address: str | None = None
    nmac_km: float = spec(0.1, gt=0)
    save_episodes: int = spec(1, ge=0)
    # the off-nominal world (layered_atm.perception, wind, actuation, noncooperative);
    # each nominal at its default
    noise_m: float = spec(0.0, ge=0)
    nav_noise_m: float = spec(0.0, ge=0)
    dropout: float = spec(0.0, ge=0, lt=1)
    sensing_delay_s: float = spec(0.0, ge=0)
    no_sensing_extrapolation: bool = False
    track_window_s: float = spec(5.0, ge=0)
    coast_s: float = spec(5.0, ge=0)
    command_delay_s: float = spec(0.0, ge=0)
    no_delay_compensation: bool = False
    no_intent_broadcast: bool = False
    wind_kt: float = spec(0.0, ge=0)
    wind_from_deg: float = 270.0
    wind_spread_kt: float = spec(0.0, ge=0)
    wind_from_spread_deg: float = spec(0.0, ge=0, le=180)
    gust_kt: float = spec(0.0, ge=0)
    noncoop: int = spec(0, ge=0)
    noncoop_mode: str = spec("route", choices=NONCOOP_MODES)
    noncoop_start_s: float = spec(0.0, ge=0)
    noncoop_declared: bool = False
    detect_window_s: float = spec(3.0, ge=0)
    fault: int = spec(0, ge=0)
    fault_turn_fraction: float = spec(0.5, gt=0, le=1)
    fault_accel_fraction: float = spec(0.5, gt=0, le=1)
    fault_brake_fraction: float = spec(0.5, gt=0, le=1)
    fault_v_max_kt: float = spec(120.0, gt=0)
    fault_undeclared: bool = False
    progress: bool = True
    flow: str = spec("fixed", choices=FLOW_MODES)
    merge_gap_km: float | None = spec(None, ge=0)
    merge_spacing_km: float | None = spec(None, gt=0)
    merge_angle_free_deg: float | None = spec(None, gt=0, le=180)

    def validate(self) -> None:
        """Cross-field rules (each field's own type and bounds: :meth:`checked`)."""
        if not self.agents:
            raise ConfigError("--agents needs at least one aircraft count")
        for n in self.agents:
            if n < 1:
                raise ConfigError(f"--agents {n}: aircraft counts must be >= 1")
        if len(set(self.agents)) != len(self.agents):
            raise ConfigError(f"--agents {list(self.agents)}: repeated aircraft count")
        if self.heterogeneous >= 1 and not float(self.heterogeneous).is_integer():
            raise ConfigError(
                f"--heterogeneous {self.heterogeneous!r} must be an integer "
                "K >= 0 or a fraction 0 < x < 1"
            )
        if self.address and self.backend != "ray":
            raise ConfigError("--address is only used with --backend ray")
        if self.filter_walls and self.filter != "cbf":
            raise ConfigError(f"--filter-walls needs --filter cbf (got --filter {self.filter})")
        check_fallback_flags(self)
        if self.controller == "rule" and self.policy is not None:
            raise ConfigError("--policy is only used with --controller marl")
        for name in FLOW_PARAMETERS:
            if getattr(self, name) is not None and self.flow != "adaptive":
                raise ConfigError(
                    f"{flag_of(name)} is a parameter of --flow adaptive (got --flow {self.flow})"
                )
        if self.spawn_lookahead_s not in (0.0, SPAWN_LOOKAHEAD_S) and self.spawn != "metered":
            raise ConfigError(
                f"--spawn-lookahead-s {self.spawn_lookahead_s:g} needs --spawn metered "
                f"(got --spawn {self.spawn})"
            )
        if self.flow != "fixed" and self.spawn != "metered":
            raise ConfigError(
                f"--flow {self.flow} needs --spawn metered (got --spawn {self.spawn})"
            )
        for name in (
            "sensing_delay_s",
            "track_window_s",
            "coast_s",
            "command_delay_s",
            "detect_window_s",
        ):
            v = getattr(self, name)
            if not float(v).is_integer():
                raise ConfigError(
                    f"{flag_of(name)} {v!r} must be a whole number of seconds (1 s steps)"
                )
        if self.wind_spread_kt > self.wind_kt:
            raise ConfigError(
                f"--wind-spread-kt {self.wind_spread_kt:g} exceeds --wind-kt {self.wind_kt:g} "
                "(the drawn wind speed would be negative)"
            )
        if self.noncoop_declared and not self.noncoop:
            raise ConfigError("--noncoop-declared needs --noncoop K (K > 0)")
        if self.noncoop + self.fault > min(self.agents):
            raise ConfigError(
                f"--noncoop {self.noncoop} + --fault {self.fault} exceeds the smallest "
                f"aircraft count of --agents ({min(self.agents)})"
            )

    def checked(self) -> EvalConfig:
        """This config, every field and rule checked (ConfigError naming the flag)."""
        try:
            check_fields(self)
        except ConfigError as exc:
            raise ConfigError(_as_flag(str(exc))) from None
        self.validate()
        return self

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace, **fixed: Any) -> EvalConfig:  # noqa: ANN401
        """The config of parsed flags (those :func:`add_eval_arguments` declared; the
        others keep their defaults); ``fixed`` sets fields the command decides itself."""
        names = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in vars(ns).items() if k in names}
        values.update(fixed)
        if isinstance(values.get("heterogeneous"), str) or values.get("heterogeneous") is None:
            values["heterogeneous"] = parse_heterogeneous(values.get("heterogeneous"))
        if "agents" in values:
            values["agents"] = tuple(values["agents"])
        return cls(**values).checked()


def check_fallback_flags(values: Any) -> None:  # noqa: ANN401
    """ConfigError where ``values`` (an :class:`EvalConfig`, or parsed flags that may lack
    some of these) sets the CBF filter's ``evasion``, ``evade_trigger``, ``filter_gamma``
    or ``filter_barrier`` with a ``filter`` other than ``cbf``."""
    for name in ("evasion", "evade_trigger", "filter_gamma", "filter_barrier"):
        value = getattr(values, name, None)
        if value is not None and values.filter != "cbf":
            raise ConfigError(
                f"{flag_of(name)} {value} needs --filter cbf (got --filter {values.filter})"
            )


def flag_of(name: str) -> str:
    """The command-line flag of the :class:`EvalConfig` field ``name``: ``--trials``,
    ``--episode-s``; ``--traffic`` for ``traffic_mode``."""
    return FLAGS.get(name, {}).get("flag", "--" + name.replace("_", "-"))


def _as_flag(message: str) -> str:
    """``trials=0 must be >= 1`` -> ``--trials 0 must be >= 1``."""
    for f in dataclasses.fields(EvalConfig):
        for sep in ("=", "["):
            if message.startswith(f.name + sep):
                rest = message[len(f.name) + 1 :] if sep == "=" else message[len(f.name) :]
                return f"{flag_of(f.name)} {rest}"
    return message


def parse_heterogeneous(value: str | float | None) -> float:
    """``K`` (int >= 0) or a fraction ``0 < x < 1``; returned as a float."""
    if value is None:
        return 0.0
    try:
        x = float(value)
    except ValueError:
        raise ConfigError(
            f"--heterogeneous {value!r} must be an integer K >= 0 or a fraction 0 < x < 1"
        ) from None
    if not math.isfinite(x) or x < 0 or (x >= 1 and not x.is_integer()):
        raise ConfigError(
            f"--heterogeneous {value!r} must be an integer K >= 0 or a fraction 0 < x < 1"
        )
    return x


# ---------------------------------------------------------------------------- flags
FLAGS: dict[str, dict[str, Any]] = {
    "scenario": {
        "help": "built-in network (single, merge, double_merge, split_merge, "
        "combined, city) or a network YAML file"
    },
    "agents": {"type": int, "nargs": "+", "metavar": "N", "help": "aircraft counts"},
    "trials": {
        "type": int,
        "help": "trials per aircraft count (default: the paper's, 50 for 10-30, 10 for 40 or more)",
    },
    "filter": {
        "choices": FILTERS,
        "help": "tactical safety layer: cbf (the CBF-QP filter, safety.CBFFilter), mvp "
        "(the modified voltage potential conflict resolution of BlueSky, safety.MVPFilter) "
        "or none",
    },
    "filter_walls": {
        "action": "store_true",
        "help": "with --filter cbf: add the corridor-wall barrier, which keeps "
        "aircraft inside their corridor where separation allows "
        "(safety.CBFConfig.corridor_walls)",
    },
    "evasion": {
        "choices": EVASIONS,
        "help": "with --filter cbf: the brake-and-turn-away command where the QP cannot "
        "certify separation turns away from the most critical neighbour's bearing "
        "(bearing), takes the best of three turns, braking or holding speed, against "
        "the neighbours' motion (predictive), or the latter unless the run has sensing or "
        "command delays (auto); default: auto under --dynamics paper, bearing under "
        "authors_code (safety.CBFConfig.evasion)",
    },
    "evade_trigger": {
        "choices": EVADE_TRIGGERS,
        "help": "with --filter cbf: where the QP cannot certify separation, the "
        "brake-and-turn-away command replaces its command when that command violates a "
        "pair's barrier condition (condition) or only when it also takes the pair out of "
        "the safe set at the next step (safe_set); default: safe_set under --dynamics "
        "paper, condition under authors_code (safety.CBFConfig.evade_trigger)",
    },
    "filter_gamma": {
        "type": float,
        "metavar": "G",
        "help": "with --filter cbf: the barrier's decay rate gamma in (0, 1] (1: a command "
        "is changed only where it would put a pair into predicted conflict at the next "
        "step); default: 1 under --dynamics paper in the nominal world, 0.6 in an "
        "off-nominal one (noise, delays, dropout, wind, degraded or non-cooperative "
        "aircraft), 0.3 under authors_code (safety.CBFConfig.gamma)",
    },
    "filter_barrier": {
        "choices": FILTER_BARRIERS,
        "help": "with --filter cbf: the separation barrier (safety.CBFConfig.barrier): "
        "turn_aware (straight flight up to each aircraft's next route turn, along the next "
        "corridor after it; the default under --dynamics paper), closest_approach "
        "(straight flight over the look-ahead; the default under authors_code), route "
        "(along the routes) or hocbf_distance (the distance itself)",
    },
    "controller": {
        "choices": CONTROLLERS,
        "help": "flow-shaping policy (default: marl once the shipped checkpoint "
        "controllers/checkpoints/default.pt exists, else rule)",
    },
    "policy": {
        "metavar": "PATH",
        "help": "learned policy: a shipped name (default, default_nominal, authors_code) or a "
        "checkpoint file (implies --controller marl; without it, the shipped "
        "policy trained for --dynamics)",
    },
    "heterogeneous": {
        "metavar": "K",
        "help": "K aircraft per episode limited to 140 kt, or a fraction (0.3 = round(0.3 N))",
    },
    "dynamics": {"choices": DYNAMICS_PROFILES, "help": "dynamics profile"},
    "spawn": {"choices": SPAWN_MODES, "help": "entry: metered at each entry point, or queued"},
    "spawn_lookahead_s": {
        "type": float,
        "metavar": "S",
        "help": "metered entry: also hold a release while another aircraft is predicted "
        "(both in straight flight) to come within twice the separation of it within S "
        "seconds, not only while one is that close to the spawn point (default "
        "%(default)g; 0: the distance check alone, the paper's rule; "
        "layered_atm.config.EnvConfig.spawn_lookahead_s)",
    },
    "traffic_mode": {
        "flag": "--traffic",
        "choices": TRAFFIC_MODES,
        "help": "per-trial randomness of the traffic: shuffled route and entry "
        "order, jittered release times, spawn points, headings "
        "(layered_atm.config.TrafficConfig); deterministic: every trial's "
        "traffic as the simulator's default",
    },
    "route_assignment": {"choices": ROUTE_ASSIGNMENTS, "help": "routes of the aircraft"},
    "episode_s": {
        "type": float,
        "metavar": "S",
        "help": "episode length in s (default: per scenario and count, see docs)",
    },
    "seed": {"type": int, "help": "base seed, an integer >= 0"},
    "workers": {
        "type": int,
        "metavar": "W",
        "help": "parallel worker processes (default: all cores)",
    },
    "backend": {"choices": BACKENDS, "help": "where trials run"},
    "address": {"help": "Ray cluster address (--backend ray)"},
    "nmac_km": {"type": float, "help": "NMAC distance for the NMAC count, km"},
    "save_episodes": {
        "type": int,
        "metavar": "K",
        "help": "keep per-step records of the first K trials per count",
    },
    "out": {"metavar": "DIR", "help": "output folder"},
    "flow": {
        "choices": FLOW_MODES,
        "help": "flow layer releasing the metered aircraft: fixed (the paper's fixed "
        "metering rate), adaptive (each entry point holds its next aircraft while the "
        "approach to its merges ahead is full) or scheduled (central first-come-first-"
        "served slots at every merge) (layered_atm.flow)",
    },
    "merge_gap_km": {
        "type": float,
        "metavar": "KM",
        "help": "with --flow adaptive: hold a release while an aircraft of another stream "
        "is within this distance of it once both are projected onto the merge ahead, km "
        f"(default: {FlowConfig().merge_gap_km:g} for the rule-based controller, "
        f"{ADMISSION_DEFAULTS['marl']['merge_gap_km']:g} for the learned policy; "
        "layered_atm.flow.ADMISSION_DEFAULTS)",
    },
    "merge_spacing_km": {
        "type": float,
        "metavar": "KM",
        "help": "with --flow adaptive: the spacing per unit of speed reserve at which "
        "aircraft may enter a merge, km (default: "
        f"{FlowConfig().merge_spacing_km:g} for the rule-based controller, "
        f"{ADMISSION_DEFAULTS['marl']['merge_spacing_km']:g} for the learned policy; "
        "layered_atm.flow.ADMISSION_DEFAULTS)",
    },
    "merge_angle_free_deg": {
        "type": float,
        "metavar": "DEG",
        "help": "with --flow adaptive: a merge whose feeder corridors converge at an angle "
        "wider than this widens its spacing by (cos(DEG/2) / cos(angle/2))^3, deg in (0, 180] "
        f"(default: {FlowConfig().merge_angle_free_deg:g}, never, for the rule-based "
        f"controller, {ADMISSION_DEFAULTS['marl']['merge_angle_free_deg']:g} for the "
        "learned policy; layered_atm.flow.ADMISSION_DEFAULTS)",
    },
    "noise_m": {
        "type": float,
        "metavar": "M",
        "help": "off-nominal: position noise of the sensed traffic, standard deviation "
        "per axis, m (layered_atm.perception)",
    },
    "nav_noise_m": {
        "type": float,
        "metavar": "M",
        "help": "off-nominal: each aircraft's own navigation position error, standard "
        "deviation per axis, m",
    },
    "dropout": {
        "type": float,
        "metavar": "P",
        "help": "off-nominal: probability that an aircraft misses a given neighbour in a step",
    },
    "sensing_delay_s": {
        "type": float,
        "metavar": "S",
        "help": "off-nominal: age of the sensed traffic states, whole seconds",
    },
    "track_window_s": {
        "type": float,
        "metavar": "S",
        "help": "with --noise-m: the sensed traffic's tracker, each track the mean of the "
        "receptions of the last S seconds (whole seconds) moved ahead along the measured "
        "velocities (default 5; 0: the receptions as they are; layered_atm.perception)",
    },
    "coast_s": {
        "type": float,
        "metavar": "S",
        "help": "with --dropout: the safety filter keeps a neighbour it missed for up to S "
        "seconds after its last reception, moved ahead in straight flight, with the "
        "separation widened by how far it can have manoeuvred since (default 5; 0: this "
        "step's receptions only; layered_atm.perception)",
    },
    "command_delay_s": {
        "type": float,
        "metavar": "S",
        "help": "off-nominal: latency of every command, whole seconds (layered_atm.actuation)",
    },
    "no_sensing_extrapolation": {
        "action": "store_true",
        "help": "with --sensing-delay-s: use the delayed traffic states as they are, not "
        "moved ahead to the present by their time stamps",
    },
    "no_delay_compensation": {
        "action": "store_true",
        "help": "with --command-delay-s: the aircraft act on their present state, not "
        "the state predicted through their pending commands (latency compensation)",
    },
    "no_intent_broadcast": {
        "action": "store_true",
        "help": "with --command-delay-s: the aircraft broadcast no intent, so the latency "
        "compensation predicts every neighbour in straight flight over the delay, not "
        "through its pending commands (layered_atm.actuation)",
    },
    "wind_kt": {
        "type": float,
        "metavar": "KT",
        "help": "off-nominal: mean wind speed, kt (layered_atm.wind)",
    },
    "wind_from_deg": {
        "type": float,
        "metavar": "DEG",
        "help": "direction the wind blows from, degrees clockwise from north (+y)",
    },
    "wind_spread_kt": {
        "type": float,
        "metavar": "KT",
        "help": "with --wind-kt: each episode's mean wind speed drawn uniformly within "
        "+-KT of it (at most --wind-kt)",
    },
    "wind_from_spread_deg": {
        "type": float,
        "metavar": "DEG",
        "help": "with --wind-kt: each episode's wind direction drawn uniformly within "
        "+-DEG of --wind-from-deg (180: any direction)",
    },
    "gust_kt": {
        "type": float,
        "metavar": "KT",
        "help": "off-nominal: gusts, standard deviation per axis, kt (10 s time constant)",
    },
    "noncoop": {
        "type": int,
        "metavar": "K",
        "help": "off-nominal: K aircraft per episode that ignore the policy and the filter "
        "(layered_atm.noncooperative)",
    },
    "noncoop_mode": {
        "choices": NONCOOP_MODES,
        "help": "what the non-cooperative aircraft fly: route (their route at full speed), "
        "straight (hold heading and speed), frozen (hold the last command from "
        "--noncoop-start-s)",
    },
    "noncoop_start_s": {
        "type": float,
        "metavar": "S",
        "help": "episode time from which the non-cooperative aircraft ignore the stack",
    },
    "noncoop_declared": {
        "action": "store_true",
        "help": "with --noncoop: the non-cooperative aircraft are flagged to the others, whose "
        "CBF filters then take the whole of each pair's condition toward them",
    },
    "detect_window_s": {
        "type": float,
        "metavar": "S",
        "help": "off-nominal: an aircraft that holds its speed for S seconds (whole seconds) "
        "while in predicted conflict is flagged as not yielding, and the CBF filters take "
        "the whole of each pair's condition toward it (default 3; 0: off; "
        "layered_atm.noncooperative)",
    },
    "fault": {
        "type": int,
        "metavar": "K",
        "help": "off-nominal: K aircraft per episode with degraded actuators "
        "(--fault-turn-fraction, --fault-accel-fraction, --fault-brake-fraction, "
        "--fault-v-max-kt)",
    },
    "fault_turn_fraction": {
        "type": float,
        "help": "degraded turn rate, fraction of the profile's",
    },
    "fault_accel_fraction": {
        "type": float,
        "help": "degraded acceleration, fraction of the profile's",
    },
    "fault_brake_fraction": {
        "type": float,
        "help": "degraded braking, fraction of the profile's",
    },
    "fault_v_max_kt": {"type": float, "help": "degraded top speed, kt"},
    "fault_undeclared": {
        "action": "store_true",
        "help": "the degraded limits are not declared to the filter and the policy",
    },
}

# the EvalConfig (and TrialSpec) fields that set adaptive-flow parameters (None: the
# FlowConfig default)
FLOW_PARAMETERS = ("merge_gap_km", "merge_spacing_km", "merge_angle_free_deg")


def flow_config(values: Any) -> FlowConfig:  # noqa: ANN401
    """The :class:`~layered_atm.flow.FlowConfig` of an object with ``flow`` and the
    :data:`FLOW_PARAMETERS` (an :class:`EvalConfig` or a trial spec)."""
    return FlowConfig(mode=values.flow, **flow_parameters(values))


def flow_parameters(values: Any) -> dict[str, float]:  # noqa: ANN401
    """The :data:`FLOW_PARAMETERS` that ``values`` sets (``run.json``'s
    ``flow_parameters``; empty: the flow layer's defaults)."""
    return {n: float(getattr(values, n)) for n in FLOW_PARAMETERS if getattr(values, n) is not None}


def admission_parameters(values: Any, controller: str) -> dict[str, float]:  # noqa: ANN401
    """The adaptive-flow parameters a run of ``controller`` (``rule`` or ``marl``) flies
    with under ``--flow adaptive``: those ``values`` sets (:func:`flow_parameters`), the
    others the controller's (:data:`layered_atm.flow.ADMISSION_DEFAULTS`)."""
    require_choice("controller", controller, tuple(ADMISSION_DEFAULTS))
    return {**ADMISSION_DEFAULTS[controller], **flow_parameters(values)}


# the EvalConfig (and TrialSpec) fields of the off-nominal world, with their nominal values
OFF_NOMINAL_FIELDS = (
    "noise_m",
    "nav_noise_m",
    "dropout",
    "sensing_delay_s",
    "no_sensing_extrapolation",
    "track_window_s",
    "coast_s",
    "command_delay_s",
    "no_delay_compensation",
    "no_intent_broadcast",
    "wind_kt",
    "wind_from_deg",
    "wind_spread_kt",
    "wind_from_spread_deg",
    "gust_kt",
    "noncoop",
    "noncoop_mode",
    "noncoop_start_s",
    "noncoop_declared",
    "detect_window_s",
    "fault",
    "fault_turn_fraction",
    "fault_accel_fraction",
    "fault_brake_fraction",
    "fault_v_max_kt",
    "fault_undeclared",
)


def off_nominal_parts(values: Any) -> dict[str, Any]:  # noqa: ANN401
    """The :class:`~layered_atm.config.EnvConfig` parts (``perception``, ``wind``,
    ``actuation``, ``noncooperative``) of an object with the :data:`OFF_NOMINAL_FIELDS`
    (an :class:`EvalConfig` or a trial spec)."""
    v = {name: getattr(values, name) for name in OFF_NOMINAL_FIELDS}
    return {
        "perception": PerceptionConfig(
            position_noise_m=float(v["noise_m"]),
            dropout=float(v["dropout"]),
            sensing_delay_s=float(v["sensing_delay_s"]),
            nav_position_noise_m=float(v["nav_noise_m"]),
            extrapolate=not v["no_sensing_extrapolation"],
            track_window_s=float(v["track_window_s"]),
            coast_s=float(v["coast_s"]),
        ),
        "wind": WindConfig(
            speed_kt=float(v["wind_kt"]),
            from_deg=float(v["wind_from_deg"]),
            gust_kt=float(v["gust_kt"]),
            speed_spread_kt=float(v["wind_spread_kt"]),
            from_deg_spread=float(v["wind_from_spread_deg"]),
        ),
        "actuation": ActuationConfig(
            command_delay_s=float(v["command_delay_s"]),
            delay_compensation=not v["no_delay_compensation"],
            broadcast_intent=not v["no_intent_broadcast"],
            faults=int(v["fault"]),
            fault_turn_rate_fraction=float(v["fault_turn_fraction"]),
            fault_accel_fraction=float(v["fault_accel_fraction"]),
            fault_brake_fraction=float(v["fault_brake_fraction"]),
            fault_v_max_kt=float(v["fault_v_max_kt"]),
            fault_declared=not v["fault_undeclared"],
        ),
        "noncooperative": NonCooperativeConfig(
            count=int(v["noncoop"]),
            mode=str(v["noncoop_mode"]),
            start_s=float(v["noncoop_start_s"]),
            declared=bool(v["noncoop_declared"]),
            detect_window_s=float(v["detect_window_s"]),
        ),
    }


def off_nominal_label(values: Any) -> str:  # noqa: ANN401
    """The off-nominal conditions of ``values`` (an object with the
    :data:`OFF_NOMINAL_FIELDS`, or a mapping of them as ``run.json`` holds it) in words,
    e.g. ``traffic noise 30 m, commands 3 s late``; ``""`` when nominal."""
    if isinstance(values, dict):
        defaults = {f.name: f.default for f in dataclasses.fields(EvalConfig)}
        v = {name: values.get(name, defaults[name]) for name in OFF_NOMINAL_FIELDS}
    else:
        v = {name: getattr(values, name) for name in OFF_NOMINAL_FIELDS}
    parts = []
    if v["noise_m"]:
        tracked = f", tracked over {v['track_window_s']:g} s" if v["track_window_s"] > 1 else ""
        parts.append(f"traffic noise {v['noise_m']:g} m" + tracked)
    if v["nav_noise_m"]:
        parts.append(f"navigation error {v['nav_noise_m']:g} m")
    if v["dropout"]:
        coasted = f", filter coasts up to {v['coast_s']:g} s" if v["coast_s"] else ""
        parts.append(f"dropout {100 * v['dropout']:g}%" + coasted)
    if v["sensing_delay_s"]:
        late = f"sensing {v['sensing_delay_s']:g} s late"
        parts.append(late + (", not extrapolated" if v["no_sensing_extrapolation"] else ""))
    if v["command_delay_s"]:
        late = f"commands {v['command_delay_s']:g} s late"
        if v["no_delay_compensation"]:
            late += ", uncompensated"
        elif v["no_intent_broadcast"]:
            late += ", no intent broadcast"
        parts.append(late)
    if v["wind_kt"]:
        speed = f"{v['wind_kt']:g}"
        if v["wind_spread_kt"]:
            speed += f" +- {v['wind_spread_kt']:g}"
        frm = f"{v['wind_from_deg']:g}"
        if v["wind_from_spread_deg"] >= 180:
            frm = "any direction"
        elif v["wind_from_spread_deg"]:
            frm = f"from {frm} +- {v['wind_from_spread_deg']:g} deg"
        else:
            frm = f"from {frm} deg"
        parts.append(f"wind {speed} kt {frm}")
    if v["gust_kt"]:
        parts.append(f"gusts {v['gust_kt']:g} kt")
    if v["noncoop"]:
        flag = ", flagged" if v["noncoop_declared"] else ""
        parts.append(f"{v['noncoop']} non-cooperative ({v['noncoop_mode']}{flag})")
    if v["fault"]:
        parts.append(f"{v['fault']} degraded")
    if parts and not v["detect_window_s"]:
        parts.append("no non-yielding detection")
    return ", ".join(parts)


def add_eval_arguments(
    parser: argparse.ArgumentParser,
    names: tuple[str, ...] | None = None,
    required: tuple[str, ...] = (),
    **defaults: Any,
) -> None:  # noqa: ANN401
    """Add the flags of the :class:`EvalConfig` fields ``names`` (all, in field order, if
    None) to ``parser``; ``required`` flags have no default; ``defaults`` override the
    config's. ``progress`` is the flag ``--no-progress``; a ``"flag"`` entry of
    :data:`FLAGS` names a flag other than the field's (:func:`flag_of`)."""
    fields = {f.name: f for f in dataclasses.fields(EvalConfig)}
    for name in names or tuple(fields):
        if name == "progress":
            parser.add_argument(
                "--no-progress", dest="progress", action="store_false", help="no progress bar"
            )
            continue
        kw = dict(FLAGS[name])
        flag = flag_of(name)
        kw.pop("flag", None)
        kw["dest"] = name
        if name in required:
            parser.add_argument(flag, required=True, **kw)
            continue
        f = fields[name]
        default = defaults.get(name, None if f.default is dataclasses.MISSING else f.default)
        if kw.get("nargs") == "+" and default is not None:
            default = list(default)
        if kw.get("action") == "store_true":
            parser.add_argument(flag, default=bool(default), **kw)
            continue
        if default is not None and "help" in kw:
            shown = " ".join(map(str, default)) if isinstance(default, list) else default
            kw["help"] += f" (default: {shown})"
        parser.add_argument(flag, default=default, **kw)
