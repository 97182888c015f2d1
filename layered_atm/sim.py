"""Batched corridor-network simulator: ``E`` episodes x ``N`` aircraft as arrays.

State ``(E, N, 4)`` = x, y (m), heading (rad), speed (m/s). One :meth:`BatchedCorridorSim.step`:

1. validate the commands ``(E, N, 2)`` (turn rate rad/s, acceleration m/s^2) and
   integrate the active aircraft one Euler step (:func:`~layered_atm.dynamics.step_dynamics`);
2. check separation among the aircraft active during the step, at the step's end
   (sampled, as the paper) and exactly between steps (segment closest approach);
3. compute the corridor frame on each aircraft's current leg, classify the phase
   transition, and reveal the next corridor when the aircraft leaves the current one
   (passes its exit gate line); an aircraft is done when, after its last corridor, it is
   within ``goal_threshold_km`` of its final goal (on the randomized single corridor
   optionally: heads within ``goal_heading_tolerance_deg`` of the goal's heading; crosses
   the goal gate, the line through the goal perpendicular to its heading, within
   ``goal_threshold_km`` of the goal), and is then removed from interaction;
4. reward terms (:mod:`layered_atm.rewards`; ``time_penalty`` and ``lateral`` from the
   observation the commands were taken from, the last one returned), per-aircraft
   counters for the metrics;
5. spawn aircraft whose release time has come and whose spawn point is clear (metered:
   no aircraft in the air, nor one of a lower index released in the same step, within
   twice the separation of it); the flow layer (:mod:`layered_atm.flow`,
   ``EnvConfig.flow``) sets the release times and may hold an entry point;
6. end episodes that ran ``episode_s`` or whose aircraft are all done; with
   ``autoreset`` each ended episode restarts on its own at once (no waiting for the
   slowest episode of the batch); with ``final_obs`` too, ``info["final_obs"]`` then holds
   the observation of every episode before that restart (for value bootstrapping at the
   time limit). Without ``autoreset`` an ended episode is frozen: later steps ignore its
   commands, move, spawn and count nothing in it and leave its clock (``t``) where it
   ended, so the episodes of a batch that end early do not change, and ``episode_end`` is
   True only on the step an episode ends (:attr:`BatchedCorridorSim.ended` holds which
   have ended).

Episodes do not interact: each one's arrays are computed from its own data only, so an
episode gives the same numbers (bit for bit) whichever episodes share its batch. With
``reset(plan=plan_episodes(...))`` each episode is planned by its own generator, exactly
as a one-episode simulator reset with that seed plans it (:mod:`layered_atm.traffic`).

No Python loop runs over aircraft on this path.

:meth:`BatchedCorridorSim.state_dict` / :meth:`~BatchedCorridorSim.load_state_dict` save
and restore the mutable state as plain data (numpy arrays, the random generator's state
as a dict of ints, the reward weights as floats), so that a simulator rebuilt from the
same arguments continues exactly (resuming a training run without pickling objects).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from layered_atm import spatial_hash
from layered_atm.actuation import aircraft_limits, push_command
from layered_atm.config import EnvConfig
from layered_atm.corridor_frame import (
    IN,
    POST,
    PRE,
    CorridorFrame,
    LegGeometry,
    corridor_frame,
    phase_events,
)
from layered_atm.dynamics import check_action, step_dynamics
from layered_atm.flow import AdmissionZones, adaptive_hold, scheduled_releases
from layered_atm.kernels import pair_kernel
from layered_atm.metrics import summarize_counters
from layered_atm.network import Network
from layered_atm.noncooperative import draw_roles, non_yielding, override_commands
from layered_atm.observations import Observation, Ownship, TurnBounds, build_observation
from layered_atm.perception import SensedWorld, ground_state, navigate, sense_others
from layered_atm.rewards import (
    CurriculumSchedule,
    RewardConfig,
    RewardWeights,
    combine,
    reward_terms,
)
from layered_atm.traffic import EpisodePlan, plan_network
from layered_atm.units import KT_TO_MPS
from layered_atm.validation import ConfigError
from layered_atm.wind import episode_mean_wind, initial_gust, next_gust

COUNTERS = (
    "active_steps",
    "phase2_steps",
    "inside_steps",
    "los_sampled_steps",
    "los_exact_steps",
    "distance_m",
)
# the per-episode arrays of the mutable state (besides COUNTERS): the episode plans
# (SI units, as in EpisodePlan) and the aircraft's progress through them
STATE_ARRAYS = (
    "c_entry",
    "c_axis",
    "c_length",
    "c_width",
    "route",
    "route_len",
    "route_id",
    "leg_goal",
    "leg_goal_heading",
    "goal_cos_tolerance",
    "goal_gate",
    "spawn_state",
    "spawn_time",
    "release_time",
    "entry_id",
    "v_max",
    "state",
    "spawned",
    "done",
    "leg",
    "phase",
    "t",
    "spawn_step",
    "finish_step",
    "episode_return",
)

# the off-nominal world's per-episode arrays (allocated, and in the state, only when
# EnvConfig.off_nominal): its random key, who is non-cooperative / faulty, actuator limits,
# the speed ceilings the layers above are told, the gust, the sensed-state history
# (sensing delay, tracker) and the intents broadcast with it (command delay), the
# receptions of the last steps (coasting, non-yielding detection), the command pipeline
# (command delay) and frozen commands
WORLD_ARRAYS = (
    "world_key",
    "noncoop",
    "faulty",
    "limits",
    "v_max_declared",
    "gust",
    "wind_mean",
    "history",
    "history_active",
    "intent",
    "recent",
    "recent_visible",
    "pipeline",
    "frozen_cmd",
)


@dataclass
class StepResult:
    """What one batched step returns. ``info`` arrays are ``(E, N)`` unless noted."""

    obs: Observation
    reward: np.ndarray
    reward_terms: dict[str, np.ndarray]
    done: np.ndarray
    episode_end: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


class BatchedCorridorSim:
    """``num_envs`` independent episodes of ``num_agents`` aircraft on ``network``.

    ``obs`` is the observation last returned (by :meth:`reset`, :meth:`step` or
    :meth:`load_state_dict`): the one the next step's commands are taken from."""

    def __init__(
        self,
        network: Network,
        num_agents: int,
        num_envs: int = 1,
        config: EnvConfig | None = None,
        seed: int | None = None,
        autoreset: bool = True,
        reward_config: RewardConfig | None = None,
        curriculum: CurriculumSchedule | None = None,
        final_obs: bool = False,
    ) -> None:
        if not isinstance(num_agents, (int, np.integer)) or num_agents < 1:
            raise ConfigError(f"num_agents={num_agents!r} must be an integer >= 1")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ConfigError(f"num_envs={num_envs!r} must be an integer >= 1")
        self.network = network
        self.config = config or EnvConfig()
        self.config.validate()
        self.num_agents = int(num_agents)
        self.num_envs = int(num_envs)
        self.autoreset = autoreset
        self.final_obs = final_obs
        self.reward_config = reward_config or RewardConfig()
        self.curriculum = curriculum or CurriculumSchedule()
        self.weights: RewardWeights = self.curriculum.weights_at(1.0)
        self.route_ids: np.ndarray | None = None
        self.rng = np.random.default_rng(seed)
        self.metered = self.config.spawn == "metered" and not network.randomized
        flow = self.config.flow  # the flow layer (layered_atm.flow) of metered releases
        self.flow_zones = (
            AdmissionZones.of(network, flow, self.config.approach_km)
            if self.metered and flow.mode == "adaptive"
            else None
        )
        self.turn_bounds = TurnBounds.of(self.config.dynamics)
        self.world = self.config.off_nominal
        self.sensing_delay = self.config.perception.delay_steps(self.config.dynamics.dt_s)
        self.command_delay = self.config.actuation.delay_steps(self.config.dynamics.dt_s)
        self.track_steps = self.config.perception.track_steps(self.config.dynamics.dt_s)
        self.coast_steps = self.config.perception.coast_steps(self.config.dynamics.dt_s)
        self.detect_steps = self.config.noncooperative.detect_steps(self.config.dynamics.dt_s)
        if self.detect_steps:  # a reaction shows in the broadcast states this much later
            self.detect_steps += self.sensing_delay + self.command_delay
        # receptions kept: coasting's and the non-yielding detection's
        self.recent_steps = max(self.coast_steps, self.detect_steps)
        self._state_names = STATE_ARRAYS + (WORLD_ARRAYS if self.world else ())
        self._allocated = False
        self.reset(seed)

    # ------------------------------------------------------------------ setup
    def set_training_progress(self, progress: float) -> None:
        """Set the curriculum's reward weights for training progress in [0, 1]."""
        self.weights = self.curriculum.weights_at(float(np.clip(progress, 0.0, 1.0)))

    def _allocate(self, plan: EpisodePlan) -> None:
        E, N = self.num_envs, self.num_agents
        C = plan.entry.shape[1]
        R = plan.route.shape[2]
        self.c_entry = np.zeros((E, C, 2))
        self.c_axis = np.zeros((E, C, 2))
        self.c_length = np.ones((E, C))
        self.c_width = np.ones((E, C))
        self.route = np.zeros((E, N, R), dtype=np.int64)
        self.route_len = np.ones((E, N), dtype=np.int64)
        self.route_id = np.zeros((E, N), dtype=np.int64)
        self.leg_goal = np.zeros((E, N, R, 2))
        self.leg_goal_heading = np.zeros((E, N, R, 2))
        self.goal_cos_tolerance = np.full(E, -np.inf)
        self.goal_gate = np.zeros(E, dtype=bool)
        self.spawn_state = np.zeros((E, N, 4))
        self.spawn_time = np.zeros((E, N))
        self.release_time = np.zeros((E, N))
        self.entry_id = np.zeros((E, N), dtype=np.int64)
        self.v_max = np.ones((E, N))
        self.state = np.zeros((E, N, 4))
        self.spawned = np.zeros((E, N), dtype=bool)
        self.done = np.zeros((E, N), dtype=bool)
        self.leg = np.zeros((E, N), dtype=np.int64)
        self.phase = np.full((E, N), PRE, dtype=np.int8)
        self.t = np.zeros(E, dtype=np.int64)
        self.spawn_step = np.full((E, N), -1, dtype=np.int64)
        self.finish_step = np.full((E, N), -1, dtype=np.int64)
        self.counters = {k: np.zeros((E, N)) for k in COUNTERS}
        self._eidx = np.arange(E)[:, None]
        self._nidx = np.arange(N)[None, :]
        self.episode_return = np.zeros((E, N))
        if self.world:
            self.world_key = np.zeros(E, dtype=np.uint64)
            self.noncoop = np.zeros((E, N), dtype=bool)
            self.faulty = np.zeros((E, N), dtype=bool)
            self.limits = np.zeros((E, N, 3))
            self.v_max_declared = np.ones((E, N))
            self.gust = np.zeros((E, 2))
            self.wind_mean = np.zeros((E, 2))
            depth = self.sensing_delay + self.track_steps
            self.history = np.zeros((E, depth, N, 4))
            self.history_active = np.zeros((E, depth, N), dtype=bool)
            self.intent = np.zeros((E, depth, N, 4))
            self.recent = np.zeros((E, self.recent_steps, N, 4))
            self.recent_visible = np.zeros((E, self.recent_steps, N), dtype=bool)
            self.pipeline = np.zeros((E, self.command_delay, N, 2))
            self.frozen_cmd = np.zeros((E, N, 2))
        self._allocated = True

    def _load_plan(self, envs: np.ndarray, plan: EpisodePlan) -> None:
        self.c_entry[envs] = plan.entry
        self.c_axis[envs] = plan.axis
        self.c_length[envs] = plan.length
        self.c_width[envs] = plan.width
        self.route[envs] = plan.route
        self.route_len[envs] = plan.route_len
        self.route_id[envs] = plan.route_id
        self.leg_goal[envs] = plan.leg_goal
        self.leg_goal_heading[envs] = plan.leg_goal_heading
        self.goal_cos_tolerance[envs] = plan.goal_cos_tolerance
        self.goal_gate[envs] = plan.goal_gate
        self.spawn_state[envs] = plan.spawn_state
        self.spawn_time[envs] = plan.spawn_time
        self.release_time[envs] = self._release_times(plan)
        self.entry_id[envs] = plan.entry_id
        self.v_max[envs] = plan.v_max
        self.state[envs] = plan.spawn_state
        self.spawned[envs] = False
        self.done[envs] = False
        self.leg[envs] = 0
        self.phase[envs] = PRE
        self.t[envs] = 0
        self.spawn_step[envs] = -1
        self.finish_step[envs] = -1
        for c in self.counters.values():
            c[envs] = 0.0
        self.episode_return[envs] = 0.0
        if self.world:
            self._load_world(envs, plan)
        self._refresh_geometry()

    def _load_world(self, envs: np.ndarray, plan: EpisodePlan) -> None:
        """Draw the off-nominal world of the episodes ``envs`` from their keys."""
        cfg, dyn = self.config, self.config.dynamics
        key = plan.world_key
        if key is None:
            key = np.zeros(len(envs), dtype=np.uint64)
        self.world_key[envs] = key
        noncoop, faulty = draw_roles(
            key,
            self.num_agents,
            cfg.noncooperative.count,
            cfg.actuation.faults,
            cfg.noncooperative.episode_share,
        )
        self.noncoop[envs] = noncoop
        self.faulty[envs] = faulty
        self.limits[envs] = aircraft_limits(
            dyn.omega_max_radps, dyn.a_min_mps2, dyn.a_max_mps2, faulty, cfg.actuation
        )
        v_fault = np.minimum(plan.v_max, cfg.actuation.fault_v_max_kt * KT_TO_MPS)
        v_fault = np.maximum(v_fault, dyn.v_min_mps)
        self.v_max[envs] = np.where(faulty, v_fault, plan.v_max)
        self.v_max_declared[envs] = self.v_max[envs] if cfg.actuation.fault_declared else plan.v_max
        self.gust[envs] = initial_gust(cfg.wind, key)
        self.wind_mean[envs] = episode_mean_wind(cfg.wind, key)
        self.history[envs] = 0.0
        self.history_active[envs] = False
        self.intent[envs] = 0.0
        self.recent[envs] = 0.0
        self.recent_visible[envs] = False
        self.pipeline[envs] = 0.0
        self.frozen_cmd[envs] = 0.0

    def reset(
        self,
        seed: int | None = None,
        route_ids: np.ndarray | None = None,
        plan: EpisodePlan | None = None,
    ) -> Observation:
        """Start all episodes anew; ``route_ids (N,)`` fixes each aircraft's route.

        ``plan``: fly these ``E`` episode plans instead of drawing them from the
        simulator's generator (reseeded by ``seed``), which still draws the episodes of
        later autoresets. A batch of plans drawn one episode at a time
        (:func:`~layered_atm.traffic.plan_episodes`) makes each episode the one a
        one-episode simulator reset with its seed flies."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if route_ids is not None:
            self.route_ids = np.asarray(route_ids)
        if plan is None:
            plan = plan_network(
                self.network,
                self.num_envs,
                self.num_agents,
                self.config,
                self.rng,
                self.route_ids,
            )
        elif plan.spawn_state.shape[:2] != (self.num_envs, self.num_agents):
            raise ConfigError(
                f"the plan holds {plan.spawn_state.shape[0]} episodes of "
                f"{plan.spawn_state.shape[1]} aircraft; this simulator flies {self.num_envs} "
                f"of {self.num_agents}"
            )
        if not self._allocated:
            self._allocate(plan)
        self._load_plan(np.arange(self.num_envs), plan)
        self._spawn()
        self._update_cos_sin()
        frame = self._frame()
        self.phase[:] = np.where(self.active, frame.phase, PRE)
        self._push_history()
        self.obs = self._observe(frame)
        return self.obs

    def _reset_envs(self, envs: np.ndarray) -> None:
        plan = plan_network(
            self.network, len(envs), self.num_agents, self.config, self.rng, self.route_ids
        )
        self._load_plan(envs, plan)

    # ------------------------------------------------------------------ helpers
    @property
    def active(self) -> np.ndarray:
        """Aircraft in the air and not yet done ``(E, N)``."""
        return self.spawned & ~self.done

    @property
    def ended(self) -> np.ndarray:
        """Episodes that ran ``episode_s`` or whose aircraft are all done ``(E,)`` (with
        ``autoreset`` never after a step: those restart at once)."""
        return (self.t >= self.config.num_steps) | (self.spawned & self.done).all(-1)

    def _refresh_geometry(self) -> None:
        """Gather each aircraft's current-leg corridor and goal into ``leg_geometry``
        (cached between reveals)."""
        self.leg_geometry = self._leg_geometry(self.leg)

    def _leg_geometry(self, leg: np.ndarray) -> LegGeometry:
        """Each aircraft's corridor and goal on leg ``leg (E, N)`` of its route."""
        e = self._eidx
        cidx = self.route[e, self._nidx, leg]
        return LegGeometry(
            entry=self.c_entry[e, cidx],
            axis=self.c_axis[e, cidx],
            length=self.c_length[e, cidx],
            width=self.c_width[e, cidx],
            goal=self.leg_goal[e, self._nidx, leg],
            last_leg=leg >= self.route_len - 1,
            goal_heading=self.leg_goal_heading[e, self._nidx, leg],
        )

    def _frame(self) -> CorridorFrame:
        """Corridor frame of every aircraft on its current leg."""
        g = self.leg_geometry
        return corridor_frame(self.state[..., :2], g.entry, g.axis, g.length, g.width)

    def _update_cos_sin(self) -> None:
        th = self.state[..., 2]
        self._cos_sin = (np.cos(th), np.sin(th))

    def _ownship(self, active: np.ndarray) -> Ownship:
        """The aircraft's own kinematics now, with ``active`` as the active set."""
        return Ownship(self.state, self._cos_sin[0], self._cos_sin[1], active, self.v_max)

    def _observe(self, frame: CorridorFrame) -> Observation:
        """The observation now, given the corridor frame ``frame`` of the current legs
        (true positions); in an off-nominal world, through the perception model."""
        if not self.world:
            return build_observation(
                self._ownship(self.active),
                self.leg_geometry,
                frame,
                self.config.max_neighbors,
                self.config.sensing_radius_km * 1000.0,
                self.turn_bounds,
            )
        cfg = self.config.perception
        wind = self.wind_mps()
        ground = ground_state(self.state, wind)
        nav = navigate(ground, cfg, self.world_key, self.t)
        m = self.track_steps
        if self.sensing_delay or m > 1:  # the receptions measured d steps ago and before
            window, window_visible = self.history[:, :m], self.history_active[:, :m]
            delayed, visible = window[:, -1], window_visible[:, -1] & self.active
        else:
            window = window_visible = None
            delayed, visible = ground, self.active
        others = sense_others(delayed, cfg, self.world_key, self.t, window, window_visible)
        predicted = self.command_delay and self.config.actuation.delay_compensation
        if predicted:
            nav, others = self._predict(nav, others, visible, wind)
        g = self.leg_geometry
        if nav is not ground:  # the aircraft's own view of its position, hence its frame
            frame = corridor_frame(nav[..., :2], g.entry, g.axis, g.length, g.width)
        if predicted:  # past the exit when its command acts: on the next leg by then
            ahead = self.active & (frame.phase == POST) & ~g.last_leg
            if ahead.any():
                g = self._leg_geometry(self.leg + ahead)
                frame = corridor_frame(nav[..., :2], g.entry, g.axis, g.length, g.width)
        nc = self.config.noncooperative
        flagged = self.noncoop.copy() if nc.declared else None
        if self.detect_steps:
            seen = non_yielding(
                others,
                visible,
                self.recent,
                self.recent_visible,
                nc,
                self.detect_steps,
                self.config.separation_m,
                self.config.sensing_radius_km * 1000.0,
            )
            flagged = seen if flagged is None else flagged | seen
        k = self.coast_steps
        sensed = SensedWorld(
            others=others,
            visible=visible,
            key=self.world_key,
            step=self.t.copy(),
            dropout=cfg.dropout,
            limits=self.limits if self.config.actuation.fault_declared else None,
            flagged=flagged,
            recent=self.recent[:, :k].copy() if k else None,
            recent_visible=self.recent_visible[:, :k].copy() if k else None,
            dt_s=self.config.dynamics.dt_s,
        )
        th = nav[..., 2]
        own = Ownship(nav, np.cos(th), np.sin(th), self.active, self.v_max_declared)
        return build_observation(
            own,
            g,
            frame,
            self.config.max_neighbors,
            self.config.sensing_radius_km * 1000.0,
            self.turn_bounds,
            sensed,
        )

    def _predict(
        self, nav: np.ndarray, others: np.ndarray, visible: np.ndarray, wind: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Latency compensation (:mod:`layered_atm.actuation`): the own navigation state
        and the sensed others (``visible``: received this step) ``d`` steps ahead, when the
        command now issued will act."""
        own = self.state.copy()  # heading and airspeed: the aircraft's own air data
        own[..., :2] = nav[..., :2]
        own = self._fly_pending(own, wind)
        ahead = others.copy()
        lead = self.command_delay * self.config.dynamics.dt_s
        ahead[..., 0] += lead * others[..., 3] * np.cos(others[..., 2])
        ahead[..., 1] += lead * others[..., 3] * np.sin(others[..., 2])
        if self.config.actuation.intent_shared:  # the intent sent with each reception
            ahead += np.where(visible[..., None], self.intent[:, self.track_steps - 1], 0.0)
        return own, ahead

    def _fly_pending(self, air: np.ndarray, wind: np.ndarray | None) -> np.ndarray:
        """The ground state ``(E, N, 4)`` of the air state ``air`` flown through the
        pending commands (the pipeline) with each aircraft's limits and the wind ``wind``."""
        dyn = self.config.dynamics
        for k in range(self.command_delay):
            air = step_dynamics(air, self.pipeline[:, k], dyn, self.v_max, None, self.limits, wind)
        return ground_state(air, wind)

    def _broadcast_intent(self, wind: np.ndarray | None) -> np.ndarray:
        """Each aircraft's intent ``(E, N, 4)`` (:mod:`layered_atm.actuation`, "Intent
        broadcast"): the deviation from straight flight that its pending commands make over
        the command delay; zero for the non-cooperative aircraft."""
        now = ground_state(self.state, wind)
        ahead = self._fly_pending(self.state, wind)
        lead = self.command_delay * self.config.dynamics.dt_s
        delta = ahead - now
        delta[..., 0] -= lead * now[..., 3] * np.cos(now[..., 2])
        delta[..., 1] -= lead * now[..., 3] * np.sin(now[..., 2])
        delta[..., 2] = np.mod(delta[..., 2] + np.pi, 2.0 * np.pi) - np.pi
        return np.where(self.noncoop[..., None], 0.0, delta)

    def wind_mps(self) -> np.ndarray | None:
        """The wind now ``(E, 2)`` (m/s, :mod:`layered_atm.wind`), or None when calm."""
        if not (self.world and self.config.wind.enabled):
            return None
        return self.wind_mean + self.gust

    def _push_receptions(self) -> None:
        """Keep the receptions of the observation this step's commands come from (the
        latest first), for coasting (:mod:`layered_atm.perception`) and the non-yielding
        detection (:mod:`layered_atm.noncooperative`)."""
        if not self.recent_steps:
            return
        sensed = self.obs.sensed
        self.recent[:, 1:] = self.recent[:, :-1]
        self.recent_visible[:, 1:] = self.recent_visible[:, :-1]
        self.recent[:, 0] = sensed.others
        self.recent_visible[:, 0] = sensed.visible

    def _push_history(self) -> None:
        """Append the current ground states to the sensing history (oldest first; kept
        only with a sensing delay or a tracker), and the intents broadcast with them."""
        if not self.world:
            return
        kept = self.sensing_delay or self.track_steps > 1
        if kept:
            self.history[:, :-1] = self.history[:, 1:]
            self.history_active[:, :-1] = self.history_active[:, 1:]
            self.history[:, -1] = ground_state(self.state, self.wind_mps())
            self.history_active[:, -1] = self.active
        if self.config.actuation.intent_shared:
            self.intent[:, :-1] = self.intent[:, 1:]
            self.intent[:, -1] = self._broadcast_intent(self.wind_mps())

    def _release_times(self, plan: EpisodePlan) -> np.ndarray:
        """The earliest release ``(M, N)`` s the flow layer allows the aircraft of
        ``plan``: their demand (entry) times, or under the ``scheduled`` flow layer their
        slots (:func:`~layered_atm.flow.scheduled_releases`)."""
        cfg = self.config
        if not (self.metered and cfg.flow.mode == "scheduled"):
            return plan.spawn_time
        return scheduled_releases(
            self.network,
            plan.spawn_time,
            plan.route_id,
            plan.entry_id,
            plan.v_max,
            cfg.flow,
            cfg.separation_km,
            cfg.spawn_speed_kt,
            cfg.approach_km,
        )

    def _spawn(self, running: np.ndarray | None = None) -> np.ndarray:
        """Spawn aircraft whose release time has come and whose spawn point is clear, in
        the episodes ``running (E,)`` (default all); under the ``adaptive`` flow layer
        only where the entry point's admission rule lets it (:mod:`layered_atm.flow`)."""
        waiting = ~self.spawned
        if running is not None:
            waiting &= running[:, None]
        if not waiting.any():
            return np.zeros_like(waiting)
        now = self.t * self.config.dynamics.dt_s
        cand = waiting & (self.release_time <= now[:, None] + 1e-9)
        if not cand.any():
            return cand
        if self.metered:
            cand &= self._first_waiting_at_entry(waiting)
            cand = self._clear_of_traffic(cand)
            if self.flow_zones is not None and cand.any():
                hold = adaptive_hold(
                    self.flow_zones,
                    self.state[..., :2],
                    self.state[..., 3],
                    self.active,
                    self.route_id,
                    self.route,
                    self.leg,
                )
                cand &= ~hold[self._eidx, self.entry_id]
            if (cand.sum(-1) > 1).any():  # released in the same step at other entry points
                cand = self._apart_from_lower(cand)
        self.state = np.where(cand[..., None], self.spawn_state, self.state)
        self.spawned |= cand
        self.spawn_step = np.where(cand, self.t[:, None], self.spawn_step)
        return cand

    def _first_waiting_at_entry(self, waiting: np.ndarray) -> np.ndarray:
        """``(E, N)``: the aircraft that are first in line at their entry point, the
        waiting one with the earliest release time (ties: the lowest index), found by
        sorting the aircraft by (episode, entry, release time, index): one sort, not a
        comparison of all pairs."""
        E, N = waiting.shape
        env = np.broadcast_to(np.arange(E)[:, None], (E, N)).ravel()
        entry, st = self.entry_id.ravel(), self.release_time.ravel()
        w = waiting.ravel()
        order = np.lexsort((np.tile(np.arange(N), E), st, entry, env, ~w))
        order = order[: int(w.sum())]  # the waiting aircraft, in line order
        group = env[order] * (int(entry.max(initial=0)) + 1) + entry[order]
        head = np.ones(len(order), dtype=bool)
        head[1:] = group[1:] != group[:-1]
        first = np.zeros(E * N, dtype=bool)
        first[order[head]] = True
        return first.reshape(E, N)

    def _clear_of_traffic(self, cand: np.ndarray) -> np.ndarray:
        """``cand`` less the aircraft whose spawn point has active traffic within twice
        the separation (distances from the candidates' spawn points only), and, with
        ``spawn_lookahead_s`` > 0, whose spawn state has active traffic predicted that
        close within the look-ahead: the straight-flight closest approach over
        t in [0, T] of r = p_j - p_c, w = v_j - v_c, t* = clip(-r.w / |w|^2, 0, T)."""
        ce, ci = np.nonzero(cand)
        if not len(ce):
            return cand
        d = self.state[ce, :, :2] - self.spawn_state[ce, ci, None, :2]
        dist = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
        horizon = self.config.spawn_lookahead_s
        if horizon > 0:
            s, o = self.spawn_state[ce, ci], self.state[ce]
            w = o[..., 3:4] * np.stack((np.cos(o[..., 2]), np.sin(o[..., 2])), axis=-1)
            w = w - (s[:, 3:4] * np.column_stack((np.cos(s[:, 2]), np.sin(s[:, 2]))))[:, None]
            ww = (w**2).sum(-1)
            t = np.clip(-(d * w).sum(-1) / np.where(ww > 0, ww, 1.0), 0.0, horizon)
            miss = d + t[..., None] * w
            dist = np.minimum(dist, np.sqrt(miss[..., 0] ** 2 + miss[..., 1] ** 2))
        blocked = (self.active[ce] & (dist < 2.0 * self.config.separation_m)).any(-1)
        out = cand.copy()
        out[ce[blocked], ci[blocked]] = False
        return out

    def _apart_from_lower(self, cand: np.ndarray) -> np.ndarray:
        """``cand`` less the aircraft whose spawn point is within twice the separation of
        a lower-indexed candidate's of the same episode (several entry points releasing
        in one step)."""
        ce, ci = np.nonzero(cand)
        p = self.spawn_state[ce, ci, :2]
        d = p[:, None, :] - p[None, :, :]
        near = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2) < 2.0 * self.config.separation_m
        lower = (ce[:, None] == ce[None, :]) & (ci[None, :] < ci[:, None])
        drop = (near & lower).any(-1)
        out = cand.copy()
        out[ce[drop], ci[drop]] = False
        return out

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray) -> StepResult:
        E, N = self.num_envs, self.num_agents
        running = ~self.ended  # all episodes with autoreset
        act = self.active & running[:, None]
        u = check_action(action, (E, N, 2))
        cfg = self.config
        dt = cfg.dynamics.dt_s
        pos0 = self.state[..., :2].copy()
        limits = wind = None
        if self.world:
            self._push_receptions()
            u, limits, wind = self._world_inputs(u, act, running)
        new = step_dynamics(self.state, u, cfg.dynamics, self.v_max, self._cos_sin, limits, wind)
        if wind is None:
            self.counters["distance_m"] += np.where(act, self.state[..., 3] * dt, 0.0)
        else:
            moved_m = np.hypot(new[..., 0] - pos0[..., 0], new[..., 1] - pos0[..., 1])
            self.counters["distance_m"] += np.where(act, moved_m, 0.0)
            self.gust = np.where(
                running[:, None],
                next_gust(cfg.wind, self.gust, self.world_key, self.t, dt),
                self.gust,
            )
        self.state = np.where(act[..., None], new, self.state)
        self._update_cos_sin()

        # separation among aircraft active during the step (sampled and exact in-step)
        c, s = self._cos_sin
        vel = np.stack([self.state[..., 3] * c, self.state[..., 3] * s], axis=-1)
        if wind is not None:  # ground velocity (the closing rate of the separation term)
            vel = vel + wind[:, None, :]
        min_sampled, min_exact, n_collide, sep_severity = pair_kernel(
            pos0,
            self.state[..., :2],
            vel,
            act,
            cfg.separation_m,
            self.reward_config.separation_radius_km * 1000.0,
            self.reward_config.closing_gain,
            spatial_hash.GRID_MIN_AIRCRAFT,
        )
        sep = cfg.separation_m
        los_sampled = act & (min_sampled < sep)
        los_exact = act & (min_exact < sep)

        # corridor frame, phase transitions, corridor reveal, goal
        frame = self._frame()
        events = phase_events(self.phase, frame.phase, frame.d_center, self.leg_geometry.width)
        for name in ("entered", "gate_missed", "exited", "exit_missed", "skipped", "reversed"):
            setattr(events, name, getattr(events, name) & act)
        advance = act & (frame.phase == POST) & ~self.leg_geometry.last_leg
        if advance.any():
            self.leg += advance
            self._refresh_geometry()
            frame = self._frame()
            events.reversed &= ~advance
        self.phase = np.where(act, frame.phase, self.phase)
        geom = self.leg_geometry
        goal, last, hdg = geom.goal, geom.last_leg, geom.goal_heading
        dx, dy = self.state[..., 0] - goal[..., 0], self.state[..., 1] - goal[..., 1]
        thr = cfg.goal_threshold_km * 1000.0
        at_goal = np.hypot(dx, dy) <= thr
        if self.goal_gate.any():  # training option; the paper's goal is the circle
            past_gate = (dx * hdg[..., 0] + dy * hdg[..., 1] >= 0.0) & (
                np.abs(dx * hdg[..., 1] - dy * hdg[..., 0]) <= thr
            )
            at_goal = np.where(self.goal_gate[:, None], past_gate, at_goal)
        cos_err = self._cos_sin[0] * hdg[..., 0] + self._cos_sin[1] * hdg[..., 1]
        aligned = cos_err >= self.goal_cos_tolerance[:, None]
        reached = act & last & (frame.phase == POST) & at_goal & aligned

        terms = reward_terms(
            self._ownship(act),
            geom,
            frame,
            events,
            reached,
            sep_severity,
            n_collide,
            self.turn_bounds,
            self.obs.vector,
            self.reward_config,
        )
        reward = combine(terms, self.weights)
        self.episode_return += reward

        c = self.counters
        c["active_steps"] += act
        c["phase2_steps"] += act & (frame.phase == IN)
        c["inside_steps"] += act & frame.inside
        c["los_sampled_steps"] += los_sampled
        c["los_exact_steps"] += los_exact

        self.t += running
        self.done |= reached
        self.finish_step = np.where(reached, self.t[:, None], self.finish_step)
        spawned_now = self._spawn(running)
        self._push_history()
        episode_end = running & self.ended

        info: dict[str, Any] = {
            "active": act,
            "phase": frame.phase,
            "inside": frame.inside & act,
            "leg": self.leg.copy(),
            "los_sampled": los_sampled,
            "los_exact": los_exact,
            "min_dist_sampled_m": min_sampled,
            "min_dist_exact_m": min_exact,
            "reached_goal": reached,
            "spawned_now": spawned_now,
            "events": events,
        }
        moved = spawned_now.any()
        if episode_end.any():
            info["episode_stats"] = self.episode_statistics(episode_end)
            if self.autoreset:
                if self.final_obs:
                    if moved:
                        self._update_cos_sin()
                    info["final_obs"] = self._observe(self._frame())
                self._reset_envs(np.flatnonzero(episode_end))
                self._spawn()
                moved = True
        if moved:
            self._update_cos_sin()
            frame = self._frame()
            just_spawned = self.active & (self.spawn_step == self.t[:, None])
            self.phase = np.where(just_spawned, frame.phase, self.phase)
        self.obs = self._observe(frame)
        return StepResult(self.obs, reward, terms, reached, episode_end, info)

    def _world_inputs(
        self, u: np.ndarray, act: np.ndarray, running: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The commands that act this step in the off-nominal world (non-cooperative
        aircraft's own, then the command pipeline), the actuator limits ``(E, N, 3)`` and
        the wind ``(E, 2)`` (None when calm)."""
        cfg = self.config
        u = np.where(act[..., None], u, 0.0)
        if cfg.noncooperative.enabled:
            t_s = self.t * cfg.dynamics.dt_s
            u = override_commands(
                cfg.noncooperative, u, self.noncoop, self.frozen_cmd, t_s, self.obs, self.limits
            )
        if self.command_delay:
            u = push_command(self.pipeline, u, running)
        return u, self.limits, self.wind_mps()

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """A copy of the mutable state, as plain data: ``arrays`` (each of
        :data:`STATE_ARRAYS`, and in an off-nominal world of :data:`WORLD_ARRAYS`; units as
        held: m, rad, m/s, s, steps), ``counters``
        (:data:`COUNTERS`), ``rng`` (the generator's ``bit_generator.state``, a dict of
        ints), ``weights`` (the current reward weights) and ``route_ids`` (None or the
        fixed route of each aircraft). Caches (current-leg geometry, heading cos/sin)
        are derived from these and not included."""
        return {
            "arrays": {k: getattr(self, k).copy() for k in self._state_names},
            "counters": {k: v.copy() for k, v in self.counters.items()},
            "rng": self.rng.bit_generator.state,
            "weights": self.weights.as_dict(),
            "route_ids": None if self.route_ids is None else self.route_ids.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> Observation:
        """Restore a :meth:`state_dict` taken from a simulator built with the same
        arguments; return the current observation (what the last :meth:`step` or
        :meth:`reset` returned). Raises :class:`ConfigError` naming the entry (dotted
        path) that is missing or does not fit this simulator (shape, dtype)."""
        keys = {"arrays", "counters", "rng", "weights", "route_ids"}
        if not isinstance(state, dict) or set(state) != keys:
            raise ConfigError(f"simulator state must be a mapping of exactly {sorted(keys)}")
        current = {k: getattr(self, k) for k in self._state_names}
        arrays = _checked_arrays("arrays", state["arrays"], current)
        counters = _checked_arrays("counters", state["counters"], self.counters)
        rng = np.random.default_rng()
        try:
            rng.bit_generator.state = state["rng"]
            weights = RewardWeights(**state["weights"])
        except (TypeError, ValueError, KeyError) as exc:
            raise ConfigError(f"simulator state: rng or weights unusable ({exc})") from None
        route_ids = state["route_ids"]
        if route_ids is not None and not (
            isinstance(route_ids, np.ndarray) and route_ids.dtype.kind in "iu"
        ):
            raise ConfigError("simulator state: route_ids must be None or an integer array")
        for k, v in arrays.items():
            setattr(self, k, v)
        self.counters = counters
        self.rng, self.weights, self.route_ids = rng, weights, route_ids
        self._refresh_geometry()
        self._update_cos_sin()
        self.obs = self._observe(self._frame())
        return self.obs

    # ------------------------------------------------------------------ stats
    def episode_statistics(self, envs: np.ndarray) -> dict[str, np.ndarray]:
        """Per-episode metrics of the selected (boolean mask) episodes, from the
        counters, with the definitions of :mod:`layered_atm.metrics`."""
        c = {k: v[envs] for k, v in self.counters.items()}
        return summarize_counters(
            c,
            self.done[envs],
            self.spawned[envs],
            self.config.dynamics.dt_s,
            episode_return=self.episode_return[envs],
        )


def _checked_arrays(name: str, saved: Any, current: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Copies of the arrays ``saved[k]`` for each ``k`` of ``current``, each of the same
    shape and dtype as ``current[k]``; :class:`ConfigError` naming ``name.k`` otherwise."""
    if not isinstance(saved, dict) or set(saved) != set(current):
        raise ConfigError(f"simulator state: {name} must hold exactly {sorted(current)}")
    out = {}
    for k, cur in current.items():
        v = saved[k]
        if not isinstance(v, np.ndarray) or v.shape != cur.shape or v.dtype != cur.dtype:
            got = f"{v.dtype}{v.shape}" if isinstance(v, np.ndarray) else type(v).__name__
            raise ConfigError(
                f"simulator state: {name}.{k} is {got}; this simulator holds {cur.dtype}{cur.shape}"
            )
        out[k] = v.copy()
    return out
