"""Graph MAPPO with a reward curriculum: the learned flow-shaping layer (paper Sec. IV-C).

CleanRL style: read it top to bottom.

1. :class:`TrainConfig` - every hyperparameter, the training-environment randomization,
   the reward curriculum and the dynamics profile. Saved with every checkpoint.
2. :class:`ModelConfig` and the networks.

   * **Actor** (shared by all aircraft, decentralized): the 20-number rotation-invariant
     observation (phase one-hot encoded) through an ego MLP; the ego-frame neighbour
     set (variable size, masked) through a small attention encoder in the spirit of
     InforMARL (query = ego embedding, keys/values = neighbour embeddings); both into a
     Beta distribution per actuator, mapped affinely onto the actuator bounds of the
     chosen dynamics profile (turn rate rad/s, acceleration m/s^2).
   * **Critic** (centralized, training only): the same kind of encoder on the agent
     plus the mean-pooled embedding of all aircraft active in the episode.

3. :func:`train` - rollouts on the batched simulator (``num_envs`` single-corridor
   episodes x ``num_agents`` aircraft, each episode auto-resets), per-agent GAE, value
   normalization, clipped PPO objective, entropy bonus, gradient clipping, linear LR
   annealing, curriculum progress = update / num_updates, validation on held-out seeds
   with the deterministic policy, best checkpoint by validation score, checkpoints every
   ``checkpoint_every`` updates, exact resume (``train_state.pt``, below), CSV + optional
   TensorBoard logs (each reward term, weighted, per aircraft-step as ``reward/<term>``),
   tqdm progress bar.

The training state ``train_state.pt`` (written atomically at every checkpoint, read by
``resume``) is a ``torch.save`` of plain data only, read back with
``torch.load(weights_only=True)``, which builds tensors and Python containers and runs no
code from the file: ``format`` / ``format_version`` (:data:`TRAIN_STATE_FORMAT`), the
update count, best score, elapsed seconds, the train config (``to_dict``), the actor's,
critic's and optimizer's state dicts, the value normalizer (floats), the simulator's
mutable state (:meth:`MixedSim.state_dict`: arrays as tensors, its generators' states
as dicts of ints), the torch / numpy / Python global RNG states, the loss history and
the recent episodes' metrics (tensors). On resume the simulator is rebuilt from the
config and its state restored into it. A ``train_state.pkl`` (the pickle of earlier
versions) is never read.

Typed configs: :meth:`TrainConfig.validate` and :meth:`ModelConfig.validate` check every
field against its declared type (int; float: an int or float, finite; bool, never a
number; str; ``X | None``; fixed-length tuples, given as lists; mappings of a
dataclass's fields, ``Annotated[dict, C]``) before the range checks, so a bad value is
named (dotted path where nested) before anything is built from it.

Units: the policy outputs SI commands (rad/s, m/s^2); distances in configs are km,
speeds kt, times s.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import numbers
import os
import random
import reprlib
import time
import types
import typing
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from controllers.rule_based import RuleBasedController
from layered_atm.config import DynamicsConfig, EnvConfig, SingleCorridorRandomization
from layered_atm.junction_chains import junction_chains, junction_merges
from layered_atm.network import Network, load_network
from layered_atm.observations import (
    MIRROR_SIGN,
    NEIGHBOR_DIM,
    NEIGHBOR_MIRROR_SIGN,
    OBS_DIM,
    OBS_SPEC_VERSION,
    V_REF_MPS,
    Observation,
)
from layered_atm.rewards import TERMS, CurriculumSchedule, RewardConfig, RewardWeights
from layered_atm.sim import BatchedCorridorSim
from layered_atm.validation import ConfigError, require_choice

CHECKPOINT_FORMAT = "layered-atm-policy"
CHECKPOINT_FORMAT_VERSION = 1
TRAIN_STATE_FILE = "train_state.pt"
LEGACY_TRAIN_STATE_FILE = "train_state.pkl"  # earlier versions' pickle: refused, never read
TRAIN_STATE_FORMAT = "layered-atm-train-state"
TRAIN_STATE_FORMAT_VERSION = 1
# model sizes a checkpoint may ask for (larger is refused before any allocation): layer
# width (features) of the MLPs and of the neighbour embedding, attention layers, heads
MAX_WIDTH = 4096
MAX_ATTN_LAYERS = 16
MAX_ATTN_HEADS = 64
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU, "gelu": nn.GELU}
SPEED_ACTIONS = ("acceleration", "setpoint", "envelope")


# ============================================================================ typed checks
_TYPE_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _check_scalar(name: str, value: Any, tp: type, alternative: str = "") -> None:
    """``value`` is a ``tp`` (bool, int, float or str): an int counts as a float, a bool
    never as a number, a float must be finite; ``alternative`` extends the message."""
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    else:
        ok = isinstance(value, tp)
    if not ok:
        raise ConfigError(f"{name}={reprlib.repr(value)} must be {_TYPE_WORDS[tp]}{alternative}")
    if tp is float and not math.isfinite(value):
        raise ConfigError(f"{name}={value!r} must be finite")


def _check_value(name: str, value: Any, tp: Any) -> None:
    """Raise :class:`ConfigError` naming ``name`` (a dotted path) and the expected type
    unless ``value`` fits the declared type ``tp``: bool, int, float, str, ``X | None``,
    a fixed-length ``tuple[...]`` (a list or tuple) or ``Annotated[dict[...], C]`` (a
    mapping of fields of the dataclass ``C``)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is types.UnionType:  # X | None
        if value is not None:
            (inner,) = (a for a in args if a is not type(None))
            _check_scalar(name, value, inner, " or null")
    elif origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"{name}={reprlib.repr(value)} must be a list of {len(args)} "
                              "values")
        for i, (v, a) in enumerate(zip(value, args)):
            _check_value(f"{name}[{i}]", v, a)
    elif origin is Annotated:
        _check_fields(value, args[1], name)
    else:
        _check_scalar(name, value, tp)


def _check_fields(data: Any, cls: type, path: str = "") -> None:
    """``data`` is a mapping of some fields of the dataclass ``cls``, each of its declared
    type; ``path`` names the mapping in messages (a nested field's dotted path)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    label = path or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(f"{label}={reprlib.repr(data)} must be a mapping of {cls.__name__} "
                          "fields")
    unknown = set(data) - set(hints)
    if unknown:
        raise ConfigError(f"unknown {label} fields {sorted(unknown, key=str)}; allowed "
                          f"{sorted(hints)}")
    for k, v in data.items():
        _check_value(f"{path}.{k}" if path else k, v, hints[k])


def _check_types(obj: Any) -> None:
    """Every field of the dataclass instance ``obj`` is of its declared type."""
    _check_fields({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}, type(obj))


# ============================================================================ config
def _dense_single() -> dict[str, float]:
    """Training randomization (the issue's dense variant): queue gaps down to 0.3 km,
    initial speeds 60-175 kt, 20% of aircraft limited to 140 kt, heading offsets up to
    90 deg (turns onto the axis), and a goal 0.5-1.25 km past the exit at up to 45 deg off
    the axis whose heading turns twice that, +-15 deg: a junction's geometry, so that the
    policy learns to slow down before the turn that follows a corridor."""
    return {
        "spawn_gap_km_min": 0.3,
        "spawn_gap_km_max": 1.7,
        "initial_speed_kt_min": 60.0,
        "initial_speed_kt_max": 175.0,
        "slow_share": 0.2,
        "slow_v_max_kt": 140.0,
        "heading_offset_deg_max": 90.0,
        "goal_angle_deg_max": 45.0,
        "goal_offset_km_min": 0.5,
        "goal_heading_turn_ratio": 2.0,
        "goal_heading_jitter_deg": 15.0,
    }


@dataclass
class TrainConfig:
    """Every setting of a training run (saved with each checkpoint).

    Steps: ``total_steps`` counts environment steps summed over the parallel episodes
    (one batched simulator step = ``num_envs`` environment steps = ``num_envs *
    num_agents`` agent-steps).
    """

    # --- run
    seed: int = 1
    total_steps: int = 4_000_000
    torch_threads: int = 1  # 1: on 2 shared cores, 2 intra-op threads spin and run ~50x slower
    sim_threads: int = 1  # kept for checkpoint compatibility; the sim kernels run on 1 thread
    device: str = "auto"  # "auto" (cuda if available), "cpu", "cuda"
    # --- environment (paper Table I single corridor, randomized per episode)
    network: str = "single"
    num_agents: int = 5
    num_envs: int = 256
    dynamics_profile: str = "paper"
    episode_s: float = 150.0
    separation_km: float = 0.15
    max_neighbors: int = 6
    sensing_radius_km: float = 3.0
    single: Annotated[dict[str, Any], SingleCorridorRandomization] = field(
        default_factory=_dense_single)
    # share of the episodes drawn from `single`; the rest from `plain_single` (overrides
    # of the paper's Table I ranges, SingleCorridorRandomization defaults)
    dense_share: float = 0.5
    plain_single: Annotated[dict[str, Any], SingleCorridorRandomization] = field(
        default_factory=dict)
    # --- reward and curriculum (final weights; separation ramps, collision last)
    reward_weights: Annotated[dict[str, float], RewardWeights] = field(default_factory=dict)
    separation_radius_km: float = 0.3
    closing_gain: float = 1.0
    separation_window: tuple[float, float] = (0.15, 0.5)
    separation_start_scale: float = 0.0
    collision_window: tuple[float, float] = (0.4, 0.8)
    collision_start_scale: float = 0.1
    # trainer-side shaping, added to the simulator's reward: minus this per active
    # aircraft-step. The simulator's progress terms pay per distance flown, so without
    # it flying slowly costs nothing but discounting (observed: the queue slows to
    # ~70 kt and times out once the separation penalty ramps in).
    time_penalty: float = 0.3
    # minus this x min(|d_center| / w, lateral_cap) per aircraft-step in phases 1 and 2
    # (before the exit gate line): the simulator's alignment term saturates at the wall,
    # so once outside the corridor there is no gradient back into it (observed: the
    # policy flies the corridor length parallel to it, outside the walls, straight at an
    # off-axis goal). Phase 1 is included so that staying before the gate never pays.
    lateral_penalty: float = 0.0  # off in the shipped default (tried 1.0 / 0.3, see docs)
    lateral_cap: float = 5.0
    # --- model
    hidden: int = 64
    embed: int = 32
    attn_layers: int = 1
    attn_heads: int = 2
    activation: str = "tanh"
    # what the second action means (ModelConfig.speed_action): "acceleration" (the
    # command itself), "setpoint" (a target speed, flown by a proportional throttle) or
    # "envelope" (a target speed between v_min and envelope_margin x the turn envelope)
    speed_action: str = "acceleration"
    envelope_margin: float = 1.0
    # an actor exactly equivariant to mirroring the world (ModelConfig.reflection_symmetric;
    # two passes of the network per decision)
    reflection_symmetric: bool = False
    # --- PPO
    rollout_steps: int = 32
    gamma: float = 0.99
    gae_lambda: float = 0.95
    lr: float = 5e-4
    anneal_lr: bool = True
    update_epochs: int = 3
    num_minibatches: int = 4
    clip_coef: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.003
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    # the episode's time limit as a truncation, not a terminal state: aircraft still
    # flying when it ends bootstrap from the critic's value of their last observation,
    # and the critic gets no time input (the actor cannot see the clock either, so what
    # it should learn is the return without a deadline). Off: the time limit ends the
    # return, and the critic sees the elapsed share of the episode.
    bootstrap_time_limit: bool = False
    # --- warm start by behaviour cloning of the rule-based controller (0 = off): before
    # PPO, `bc_steps` steps of all `num_envs` training episodes flown by the rule-based
    # controller with Gaussian noise of `bc_noise` x half the actuator range on the
    # executed command (labels are the noise-free commands, so the recoveries are in the
    # data), then `bc_epochs` epochs fitting the actor's Beta to the labels: squared
    # error of its mean plus `bc_nll` x its negative log-likelihood. The first
    # `critic_warmup_updates` PPO updates train the critic only.
    # `bc_dagger_rounds` > 0 adds DAgger rounds after that fit: `bc_steps` more steps of
    # fresh training episodes flown by the cloned actor itself (sampled from its Beta,
    # as PPO will), labelled by the rule-based controller, added to the data, and
    # `bc_dagger_epochs` epochs refitting on all of it.
    # `bc_coef` > 0 keeps imitation in the PPO loss (demonstration-augmented policy
    # gradient): plus bc_coef x the squared error of the Beta mean to the rule-based
    # controller's command on the rollout's own states (units of BC_MSE_SCALE).
    bc_steps: int = 0
    bc_noise: float = 0.3
    bc_epochs: int = 10
    bc_minibatch: int = 512
    bc_lr: float = 1e-3
    bc_nll: float = 0.0
    critic_warmup_updates: int = 0
    bc_dagger_rounds: int = 0
    bc_dagger_epochs: int = 10
    bc_coef: float = 0.0
    # --- validation, checkpoints, logs
    eval_every: int = 10
    eval_episodes: int = 64
    eval_seed: int = 10_000
    # best.pt is chosen by "dense": S + C - 10 I on the dense single-corridor set, or by
    # "transfer": the same score, zero-shot on `transfer_chains` held-out junction chains
    # (layered_atm.junction_chains, drawn from `transfer_seed`; not the paper's networks)
    # with `transfer_agents` metered aircraft each, and `transfer_merges` held-out merges
    # (junction_merges, same seed) with `transfer_merge_agents` each: the chains have no
    # merge, so without merges the score cannot see I% at converging traffic. Transfer
    # validation runs only once the curriculum has reached its final weights (when
    # best.pt can be chosen).
    select_by: str = "dense"
    transfer_chains: int = 8
    transfer_agents: int = 10
    transfer_merges: int = 0
    transfer_merge_agents: int = 20
    transfer_episode_s: float = 400.0
    transfer_seed: int = 20_000
    checkpoint_every: int = 20
    log_window_episodes: int = 512  # training metrics: mean over the last ended episodes
    tensorboard: bool = True
    progress_bar: bool = True

    # ------------------------------------------------------------------ helpers
    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad field: not of its declared type
        (see the module docstring), or out of range. Seeds lie in [0, 2^32 - 1] (numpy's
        global seeding); the model fields are checked by :meth:`ModelConfig.validate`."""
        _check_types(self)
        if self.network != "single":
            raise ConfigError("network must be 'single' (the policy is trained on the single "
                              "corridor)")
        for name in ("total_steps", "num_agents", "num_envs", "rollout_steps", "update_epochs",
                     "num_minibatches", "eval_every", "eval_episodes", "checkpoint_every",
                     "torch_threads", "sim_threads", "transfer_chains", "transfer_agents",
                     "transfer_merge_agents", "bc_epochs", "bc_minibatch", "bc_dagger_epochs",
                     "log_window_episodes"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be an integer >= 1")
        for name in ("transfer_merges", "bc_steps", "critic_warmup_updates", "bc_dagger_rounds"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be an integer >= 0")
        for name in ("seed", "eval_seed", "transfer_seed"):
            if not 0 <= getattr(self, name) <= 2**32 - 1:
                raise ConfigError(f"{name}={getattr(self, name)!r} must lie in [0, 2**32 - 1]")
        for name in ("lr", "bc_lr", "clip_coef", "max_grad_norm", "transfer_episode_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be > 0")
        if self.target_kl is not None and not self.target_kl > 0:
            raise ConfigError(f"target_kl={self.target_kl!r} must be > 0 or null (no early "
                              "stop)")
        for name in ("vf_coef", "ent_coef", "bc_noise", "bc_nll", "bc_coef"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be >= 0")
        for name in ("gamma", "gae_lambda", "dense_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name}={getattr(self, name)!r} must lie in [0, 1]")
        require_choice("select_by", self.select_by, ("dense", "transfer"))
        require_choice("device", self.device, ("auto", "cpu", "cuda"))
        if (self.num_envs * self.rollout_steps) % self.num_minibatches:
            raise ConfigError("num_envs * rollout_steps must be divisible by num_minibatches")
        self.env_config()  # validates the environment fields
        self.env_config(plain=True)
        ModelConfig.from_train_config(self).validate()

    def dynamics(self) -> DynamicsConfig:
        return DynamicsConfig.from_profile(self.dynamics_profile)

    def env_config(self, plain: bool = False) -> EnvConfig:
        """Training environment: the dense randomization ``single`` or (``plain``) the
        paper's Table I ranges with the ``plain_single`` overrides."""
        ranges = self.plain_single if plain else self.single
        cfg = EnvConfig(
            dynamics=self.dynamics(), episode_s=self.episode_s, separation_km=self.separation_km,
            max_neighbors=self.max_neighbors, sensing_radius_km=self.sensing_radius_km,
            single=SingleCorridorRandomization(**ranges),
        )
        cfg.validate()
        return cfg

    @property
    def num_dense_envs(self) -> int:
        return int(round(self.dense_share * self.num_envs))

    def curriculum(self) -> CurriculumSchedule:
        return CurriculumSchedule(
            final=RewardWeights(**self.reward_weights),
            separation_window=tuple(self.separation_window),
            separation_start_scale=self.separation_start_scale,
            collision_window=tuple(self.collision_window),
            collision_start_scale=self.collision_start_scale,
        )

    def reward_config(self) -> RewardConfig:
        return RewardConfig(separation_radius_km=self.separation_radius_km,
                            closing_gain=self.closing_gain)

    @property
    def batch_steps(self) -> int:
        """Environment steps per update."""
        return self.num_envs * self.rollout_steps

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.batch_steps)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k in ("separation_window", "collision_window"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """A validated config from a mapping of fields (a YAML file, :meth:`to_dict`):
        missing fields keep their defaults, ``single`` overrides the dense defaults
        (:func:`_dense_single`) key by key, pairs may be lists."""
        if not isinstance(data, dict):
            raise ConfigError(f"training config must be a mapping, got {type(data).__name__}")
        _check_fields(data, cls)
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        data["single"] = {**_dense_single(), **data.get("single", {})}
        cfg = cls(**data)
        cfg.validate()
        return cfg


@dataclass
class ModelConfig:
    """Everything needed to rebuild the actor/critic exactly (saved in checkpoints).

    ``action_low``/``action_high`` = (omega rad/s, a m/s^2) bounds of the dynamics profile.

    ``speed_action`` says what the second action ``x`` in [0, 1] means:

    * ``"acceleration"``: ``a = a_min + x (a_max - a_min)``;
    * ``"setpoint"``: a target speed ``v* = v_min + x (v_max - v_min)`` (``speed_range``,
      m/s), flown by a proportional throttle ``a = clip(speed_gain (v* - v), a_min,
      a_max)``, ``v`` the aircraft's speed (observation entry 2). Braking for a turn
      is then one choice among many, not the edge of the range, and holding a speed
      needs no exact balance of the command.
    * ``"envelope"``: as ``"setpoint"``, with the top of the range at the aircraft's turn
      envelope: ``v* = v_min + x (v_cap - v_min)``, ``v_cap = clip(envelope_margin
      v_env, v_min, v_max)``, ``v_env`` the fastest speed from which the turn onto the
      next alignment gate can still be flown (``Observation.turn_envelope_mps``, from the
      aircraft's own state and corridor). The policy chooses how much slower than the
      envelope to fly (queueing, merging); it cannot choose to overshoot a turn.

    ``reflection_symmetric``: the actor is made exactly equivariant to mirroring the world
    (:data:`layered_atm.observations.MIRROR_SIGN`): its Beta logits are the mean of the
    network's logits for the observation and, mirrored back (the turn rate's alpha and
    beta swapped, which maps omega onto -omega), for the mirrored observation. A left turn
    is then flown as the mirror image of the same right turn.

    Sizes are bounded (:meth:`validate`): ``hidden`` and ``embed`` (features) at most
    :data:`MAX_WIDTH`, ``attn_layers`` at most :data:`MAX_ATTN_LAYERS`, ``attn_heads`` at
    most :data:`MAX_ATTN_HEADS`; ``obs_dim``, ``neighbor_dim`` and ``obs_spec_version``
    must be this code's observation layout.
    """

    obs_dim: int = OBS_DIM
    neighbor_dim: int = NEIGHBOR_DIM
    hidden: int = 64
    embed: int = 32
    attn_layers: int = 1
    attn_heads: int = 2
    activation: str = "tanh"
    action_low: tuple[float, float] = (-0.075, -1.0)
    action_high: tuple[float, float] = (0.075, 2.0)
    obs_spec_version: int = OBS_SPEC_VERSION
    speed_action: str = "acceleration"
    speed_range: tuple[float, float] = (0.0, 0.0)  # (v_min, v_max) m/s, for "setpoint"
    speed_gain: float = 1.0  # 1/s, for "setpoint" and "envelope"
    envelope_margin: float = 1.0  # for "envelope"
    reflection_symmetric: bool = False

    @classmethod
    def from_train_config(cls, cfg: TrainConfig) -> ModelConfig:
        dyn = cfg.dynamics()
        return cls(hidden=cfg.hidden, embed=cfg.embed, attn_layers=cfg.attn_layers,
                   attn_heads=cfg.attn_heads, activation=cfg.activation,
                   action_low=(-dyn.omega_max_radps, dyn.a_min_mps2),
                   action_high=(dyn.omega_max_radps, dyn.a_max_mps2),
                   speed_action=cfg.speed_action,
                   speed_range=(dyn.v_min_mps, dyn.v_max_mps),
                   envelope_margin=cfg.envelope_margin,
                   reflection_symmetric=cfg.reflection_symmetric)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["action_low"], d["action_high"] = list(self.action_low), list(self.action_high)
        d["speed_range"] = list(self.speed_range)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """A validated model config from :meth:`to_dict` (a checkpoint's
        ``model_config``); missing fields keep their defaults, pairs may be lists."""
        if not isinstance(data, dict):
            raise ConfigError(f"model_config must be a mapping, got {type(data).__name__}")
        _check_fields(data, cls)
        mc = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
        mc.validate()
        return mc

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first field not of its declared type or
        out of range (sizes: see the class docstring), before any network is built."""
        _check_types(self)
        for name, want in (("obs_dim", OBS_DIM), ("neighbor_dim", NEIGHBOR_DIM),
                           ("obs_spec_version", OBS_SPEC_VERSION)):
            if getattr(self, name) != want:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be {want}, the "
                                  "observation layout of this code (layered_atm.observations)")
        for name, lo, hi in (("hidden", 1, MAX_WIDTH), ("embed", 1, MAX_WIDTH),
                             ("attn_layers", 0, MAX_ATTN_LAYERS),
                             ("attn_heads", 1, MAX_ATTN_HEADS)):
            if not lo <= getattr(self, name) <= hi:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be an integer in "
                                  f"[{lo}, {hi}]")
        if self.embed % self.attn_heads:
            raise ConfigError(f"embed={self.embed} must be divisible by "
                              f"attn_heads={self.attn_heads}")
        require_choice("activation", self.activation, sorted(ACTIVATIONS))
        require_choice("speed_action", self.speed_action, SPEED_ACTIONS)
        if not all(lo < hi for lo, hi in zip(self.action_low, self.action_high)):
            raise ConfigError(f"action_low={list(self.action_low)} must lie below "
                              f"action_high={list(self.action_high)} in each component")
        if not 0.0 <= self.speed_range[0] <= self.speed_range[1]:
            raise ConfigError(f"speed_range={list(self.speed_range)} must be [v_min, v_max] "
                              "m/s with 0 <= v_min <= v_max")
        for name in ("speed_gain", "envelope_margin"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be > 0")
        if self.reflection_symmetric and self.action_low[0] != -self.action_high[0]:
            raise ConfigError("reflection_symmetric needs a turn-rate range symmetric about 0, "
                              f"got action_low[0]={self.action_low[0]}, "
                              f"action_high[0]={self.action_high[0]}")


# ============================================================================ networks
def _input_features(vector: torch.Tensor) -> torch.Tensor:
    """Observation vector (..., 20) -> network input (..., 22): the phase number
    (entry 15, 1/2/3, 0 when inactive) becomes a one-hot of the three phases."""
    phase = vector[..., 15:16]
    onehot = torch.cat([(phase == 1).float(), (phase == 2).float(), (phase == 3).float()], -1)
    return torch.cat([vector[..., :15], onehot, vector[..., 16:]], -1)


def _mlp(sizes: list[int], act: type[nn.Module], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(act())
    return nn.Sequential(*layers)


class GraphEncoder(nn.Module):
    """Ego MLP + masked multi-head attention of the ego over its neighbour set.

    Input: observation vector ``(B, 16)``, neighbours ``(B, K, 5)``, mask ``(B, K)``.
    Output ``(B, 2 * hidden)``: ego embedding (``hidden``) and the aggregated neighbour
    message (``hidden``, zero when no neighbour is in range). Neighbours are embedded
    with ``embed`` features (the per-neighbour cost dominates, so ``embed`` is kept
    small); each attention layer adds its message to the ego query (residual), so
    several layers stack.
    """

    def __init__(self, mc: ModelConfig) -> None:
        super().__init__()
        act = ACTIVATIONS[mc.activation]
        self.ego = _mlp([mc.obs_dim + 2, mc.hidden, mc.hidden], act)
        self.nbr = _mlp([mc.neighbor_dim, mc.embed, mc.embed], act)
        self.heads = mc.attn_heads
        self.layers = nn.ModuleList()
        for _ in range(mc.attn_layers):
            self.layers.append(nn.ModuleDict({
                "q": nn.Linear(mc.hidden, mc.embed), "kv": nn.Linear(mc.embed, 2 * mc.embed),
                "o": nn.Linear(mc.embed, mc.hidden),
            }))
        self.act = act()
        self.out_dim = 2 * mc.hidden

    def forward(self, vector: torch.Tensor, neighbors: torch.Tensor,
                mask: torch.Tensor) -> torch.Tensor:
        e = self.ego(_input_features(vector))
        if not self.layers:
            return torch.cat([e, torch.zeros_like(e)], -1)
        h = self.nbr(neighbors)  # (B, K, D)
        B, K, D = h.shape
        H, dh = self.heads, D // self.heads
        any_n = mask.any(-1, keepdim=True)  # (B, 1)
        bias = torch.where(mask, 0.0, -1e9).view(B, 1, 1, K)
        q_in, msg = e, torch.zeros_like(e)
        for layer in self.layers:
            q = layer["q"](q_in).view(B, H, 1, dh)
            k, v = layer["kv"](h).view(B, K, 2, H, dh).permute(2, 0, 3, 1, 4)  # (B, H, K, dh)
            w = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dh) + bias, -1)  # (B,H,1,K)
            m = (w @ v).reshape(B, D)
            msg = self.act(layer["o"](m)) * any_n
            q_in = q_in + msg
        return torch.cat([e, msg], -1)


class Actor(nn.Module):
    """Decentralized actor: graph encoder -> Beta(alpha, beta) per actuator."""

    def __init__(self, mc: ModelConfig) -> None:
        super().__init__()
        mc.validate()
        self.mc = mc
        self.encoder = GraphEncoder(mc)
        act = ACTIVATIONS[mc.activation]
        self.head = nn.Sequential(_mlp([self.encoder.out_dim, mc.hidden], act),
                                  nn.Linear(mc.hidden, 4))
        nn.init.orthogonal_(self.head[-1].weight, 0.01)
        nn.init.zeros_(self.head[-1].bias)
        self.register_buffer("low", torch.tensor(mc.action_low, dtype=torch.float32))
        self.register_buffer("high", torch.tensor(mc.action_high, dtype=torch.float32))
        self.speed_action = mc.speed_action
        self.v_lo, self.v_hi = mc.speed_range
        self.speed_gain = mc.speed_gain
        self.envelope_margin = mc.envelope_margin
        self.register_buffer("mirror", torch.from_numpy(MIRROR_SIGN.copy()), persistent=False)
        self.register_buffer("mirror_nb", torch.from_numpy(NEIGHBOR_MIRROR_SIGN.copy()),
                             persistent=False)

    def logits(self, vector: torch.Tensor, neighbors: torch.Tensor,
               mask: torch.Tensor) -> torch.Tensor:
        """Pre-softplus Beta parameters ``(B, 4)``: alpha (turn, speed), beta (turn, speed);
        for ``reflection_symmetric`` the mean over the observation and its mirror image."""
        if not self.mc.reflection_symmetric:
            return self.head(self.encoder(vector, neighbors, mask))
        both = self.head(self.encoder(torch.cat([vector, vector * self.mirror]),
                                      torch.cat([neighbors, neighbors * self.mirror_nb]),
                                      torch.cat([mask, mask])))
        own, mirrored = both.chunk(2)
        return 0.5 * (own + mirrored[..., [2, 1, 0, 3]])

    def dist(self, vector: torch.Tensor, neighbors: torch.Tensor,
             mask: torch.Tensor) -> torch.distributions.Beta:
        out = self.logits(vector, neighbors, mask)
        ab = 1.0 + F.softplus(out + 0.5413)  # softplus(0.5413) = 1: alpha = beta = 2 at init
        # alpha, beta > 1 by construction and every scored value lies inside (0, 1), so
        # torch's argument checks are skipped: same numbers, a tenth faster to fit
        return torch.distributions.Beta(ab[..., :2], ab[..., 2:], validate_args=False)

    def _top_speed(self, turn_envelope: torch.Tensor | None) -> torch.Tensor | float:
        """Top of the target-speed range (m/s): v_max, or for ``"envelope"`` the clipped
        turn envelope ``turn_envelope (...)``."""
        if self.speed_action != "envelope":
            return self.v_hi
        if turn_envelope is None:
            raise ConfigError('speed_action="envelope" needs the turn envelope '
                              "(Observation.turn_envelope_mps)")
        return torch.clamp(self.envelope_margin * turn_envelope, self.v_lo, self.v_hi)

    def to_command(self, x: torch.Tensor, vector: torch.Tensor,
                   turn_envelope: torch.Tensor | None = None) -> torch.Tensor:
        """Unit-interval sample ``(..., 2)`` -> SI command (omega rad/s, a m/s^2), for the
        aircraft whose observation is ``vector (..., OBS_DIM)`` and turn envelope
        ``turn_envelope (...)`` m/s (needed by ``speed_action="envelope"`` only)."""
        cmd = self.low + x * (self.high - self.low)
        if self.speed_action == "acceleration":
            return cmd
        target = self.v_lo + x[..., 1] * (self._top_speed(turn_envelope) - self.v_lo)
        speed = vector[..., 2] * V_REF_MPS
        accel = torch.clamp(self.speed_gain * (target - speed), self.low[1], self.high[1])
        return torch.stack([cmd[..., 0], accel], -1)

    def to_unit(self, cmd: torch.Tensor, vector: torch.Tensor,
                turn_envelope: torch.Tensor | None = None) -> torch.Tensor:
        """Inverse of :meth:`to_command`: the unit-interval action ``(..., 2)`` that
        :meth:`to_command` maps onto the SI command ``cmd (..., 2)`` (clipped to [0, 1];
        exact wherever the command is reachable)."""
        x = (cmd - self.low) / (self.high - self.low)
        if self.speed_action != "acceleration":
            target = vector[..., 2] * V_REF_MPS + cmd[..., 1] / self.speed_gain
            # an envelope at v_min leaves one reachable target: any x maps onto it
            span = torch.clamp(torch.as_tensor(self._top_speed(turn_envelope) - self.v_lo),
                               min=1e-6)
            x = torch.stack([x[..., 0], (target - self.v_lo) / span], -1)
        return x.clamp(0.0, 1.0)

    def deterministic(self, vector: torch.Tensor, neighbors: torch.Tensor, mask: torch.Tensor,
                      turn_envelope: torch.Tensor | None = None) -> torch.Tensor:
        """Mean of the Beta, mapped onto the actuator bounds (SI)."""
        return self.to_command(self.dist(vector, neighbors, mask).mean, vector, turn_envelope)


class Critic(nn.Module):
    """Centralized critic (training only): each agent's own embedding, the mean- and
    max-pooled embeddings of all aircraft active in the same episode (the global
    state, permutation invariant), the share of aircraft still active and the elapsed
    share of the episode (so time-outs are predictable and can be treated as terminal).
    Inputs are grouped per episode ``(B, N, ...)``; ``neighbors``/``mask`` are accepted
    for interface symmetry with the actor (the pooled context already covers them)."""

    def __init__(self, mc: ModelConfig) -> None:
        super().__init__()
        mc.validate()
        act = ACTIVATIONS[mc.activation]
        self.ego = _mlp([mc.obs_dim + 2, mc.hidden, mc.hidden], act)
        self.head = nn.Sequential(_mlp([3 * mc.hidden + 2, mc.hidden], act),
                                  nn.Linear(mc.hidden, 1))
        nn.init.orthogonal_(self.head[-1].weight, 1.0)

    def forward(self, vector: torch.Tensor, neighbors: torch.Tensor, mask: torch.Tensor,
                active: torch.Tensor, time_frac: torch.Tensor) -> torch.Tensor:
        N = vector.shape[1]
        z = self.ego(_input_features(vector))  # (B, N, H)
        a = active.float().unsqueeze(-1)
        cnt = a.sum(1, keepdim=True)
        mean = (z * a).sum(1, keepdim=True) / cnt.clamp(min=1.0)
        mx = torch.where(a > 0, z, torch.full_like(z, -1.0)).amax(1, keepdim=True)  # tanh range
        share = (cnt / N).expand(*z.shape[:2], 1)
        tf = time_frac.view(-1, 1, 1).expand(*z.shape[:2], 1)
        g = torch.cat([z, mean.expand_as(z), mx.expand_as(z), share, tf], -1)
        return self.head(g).squeeze(-1)


class ValueNorm:
    """Running mean/std of value targets (MAPPO value normalization)."""

    def __init__(self, eps: float = 1e-4) -> None:
        self.mean, self.var, self.count = 0.0, 1.0, eps

    def update(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        bm, bv, bc = float(x.mean()), float(x.var()), x.size
        delta, tot = bm - self.mean, self.count + bc
        self.mean += delta * bc / tot
        self.var = (self.var * self.count + bv * bc + delta**2 * self.count * bc / tot) / tot
        self.count = tot

    @property
    def std(self) -> float:
        return math.sqrt(max(self.var, 1e-8))

    def normalize(self, x):  # noqa: ANN001, ANN201 - numpy or torch
        return (x - self.mean) / self.std

    def denormalize(self, x):  # noqa: ANN001, ANN201
        return x * self.std + self.mean


# ============================================================================ helpers
def set_threads(torch_threads: int = 1, sim_threads: int = 1) -> None:
    """Thread count for torch (``sim_threads`` is accepted for old configs; the
    simulator's kernels are single-threaded).

    On the 2-core machines two intra-op torch threads next to the simulator run ~50x
    slower than one; numba's thread pool is never started (its spinning OpenMP threads
    slowed small torch ops ~100x: tanh on 960x64 from 0.04 ms to 7 ms).
    """
    del sim_threads
    torch.set_num_threads(torch_threads)


def select_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device='cuda' requested but no CUDA device is available")
    return torch.device(name)


def obs_tensors(obs: Observation | dict[str, np.ndarray],
                device: torch.device) -> tuple[torch.Tensor, ...]:
    """(vector, neighbors, mask, active) as tensors of shapes (E,N,16), (E,N,K,5), (E,N,K),
    (E,N), from an :class:`Observation` or a dict of those four arrays."""
    get = obs.get if isinstance(obs, dict) else lambda k: getattr(obs, k)
    return (torch.as_tensor(get("vector"), device=device),
            torch.as_tensor(get("neighbors"), dtype=torch.float32, device=device),
            torch.as_tensor(get("neighbor_mask"), device=device),
            torch.as_tensor(get("active"), device=device))


def save_policy_checkpoint(path: str | Path, actor: Actor, model_config: ModelConfig,
                           train_config: TrainConfig,
                           metrics: dict[str, Any] | None = None) -> None:
    """Write a policy checkpoint: actor weights + model config + train config + spec version."""
    ckpt = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "obs_spec_version": OBS_SPEC_VERSION,
        "model_config": model_config.to_dict(),
        "train_config": train_config.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()},
        "metrics": dict(metrics or {}),
    }
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)


def _rng_state() -> dict[str, Any]:
    """The global random generators' states as plain data: torch's (a byte tensor),
    numpy's legacy one (a dict, its key as a tensor) and Python's (version, the 625 ints
    of its state, the cached Gaussian)."""
    version, internal, gauss = random.getstate()
    return {"torch": torch.get_rng_state(),
            "numpy": _tensors(np.random.get_state(legacy=False)),
            "python": [version, list(internal), gauss]}


def _set_rng_state(s: dict[str, Any]) -> None:
    """Restore :func:`_rng_state`."""
    torch.set_rng_state(s["torch"])
    np.random.set_state(_arrays(s["numpy"]))
    version, internal, gauss = s["python"]
    random.setstate((version, tuple(internal), gauss))


def _tensors(tree: Any) -> Any:
    """``tree`` (nested dicts and lists) with each numpy array as a tensor (dtype and
    values kept), so that ``torch.load(weights_only=True)`` reads it back."""
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree.copy())
    if isinstance(tree, dict):
        return {k: _tensors(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_tensors(v) for v in tree]
    return tree


def _arrays(tree: Any) -> Any:
    """Inverse of :func:`_tensors`: each tensor in ``tree`` as a numpy array."""
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    if isinstance(tree, dict):
        return {k: _arrays(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_arrays(v) for v in tree]
    return tree


class MixedSim:
    """The training environment: ``num_dense_envs`` episodes of the dense randomization
    and the rest of the paper's plain ranges, two batched simulators stepped together
    and concatenated along the episode axis (each episode auto-resets on its own)."""

    def __init__(self, cfg: TrainConfig) -> None:
        net = load_network(cfg.network)
        kw = dict(reward_config=cfg.reward_config(), curriculum=cfg.curriculum(),
                  final_obs=cfg.bootstrap_time_limit)
        self.bootstrap = cfg.bootstrap_time_limit
        nd = cfg.num_dense_envs
        self.sims = []
        if nd:
            self.sims.append(BatchedCorridorSim(net, cfg.num_agents, nd, config=cfg.env_config(),
                                                seed=cfg.seed, **kw))
        if cfg.num_envs - nd:
            self.sims.append(BatchedCorridorSim(net, cfg.num_agents, cfg.num_envs - nd,
                                                config=cfg.env_config(plain=True),
                                                seed=cfg.seed + 7919, **kw))
        self.observations = [s.reset(s_seed) for s, s_seed in
                             zip(self.sims, (cfg.seed, cfg.seed + 7919))]
        self.obs = self._cat(self.observations)
        self.final_obs = self.obs

    @staticmethod
    def _cat(obs: list[Observation]) -> dict[str, np.ndarray]:
        keys = ("vector", "neighbors", "neighbor_mask", "active", "turn_envelope_mps")
        return {k: np.concatenate([getattr(o, k) for o in obs]) for k in keys}

    @property
    def time_frac(self) -> np.ndarray:
        """Elapsed share of each episode ``(E,)`` (critic input; zeros with
        ``bootstrap_time_limit``)."""
        t = np.concatenate([s.t / s.config.num_steps for s in self.sims]).astype(np.float32)
        return np.zeros_like(t) if self.bootstrap else t

    def set_training_progress(self, progress: float) -> None:
        for s in self.sims:
            s.set_training_progress(progress)

    def state_dict(self) -> dict[str, Any]:
        """The mutable state: each batched simulator's
        :meth:`~layered_atm.sim.BatchedCorridorSim.state_dict` (numpy arrays, generator
        states as dicts of ints). ``final_obs`` is not included: every step rewrites it
        before it is read."""
        return {"sims": [s.state_dict() for s in self.sims]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` taken from a ``MixedSim`` of the same config;
        :class:`ConfigError` if it does not fit."""
        sims = state.get("sims") if isinstance(state, dict) else None
        if not isinstance(sims, list) or len(sims) != len(self.sims):
            raise ConfigError(f"training environment state must hold {len(self.sims)} "
                              "simulator states")
        self.observations = [s.load_state_dict(st) for s, st in zip(self.sims, sims)]
        self.obs = self._cat(self.observations)
        self.final_obs = self.obs

    @property
    def weights(self) -> RewardWeights:
        return self.sims[0].weights

    def step(self, action: np.ndarray) -> tuple[Any, ...]:
        """Commands ``(E, N, 2)`` -> (reward, done, episode_end, list of episode stats,
        weighted sum of each reward term over all aircraft of the step). With
        ``bootstrap_time_limit``, ``final_obs`` is then the observation before each ended
        episode's restart (the new one for the others)."""
        out, start, stats = [], 0, []
        term_sums = dict.fromkeys(TERMS, 0.0)
        w = self.weights.as_dict()
        for s in self.sims:
            res = s.step(action[start:start + s.num_envs])
            start += s.num_envs
            out.append(res)
            if "episode_stats" in res.info:
                stats.append(res.info["episode_stats"])
            for k, v in res.reward_terms.items():
                term_sums[k] += w[k] * float(v.sum())
        self.observations = [r.obs for r in out]
        self.obs = self._cat(self.observations)
        if self.bootstrap:
            self.final_obs = self._cat([r.info.get("final_obs", r.obs) for r in out])
        return (np.concatenate([r.reward for r in out]), np.concatenate([r.done for r in out]),
                np.concatenate([r.episode_end for r in out]), stats, term_sums)


def bootstrap_truncated(reward: np.ndarray, active: np.ndarray, done: np.ndarray,
                        episode_end: np.ndarray, last_value: np.ndarray,
                        gamma: float) -> np.ndarray:
    """Rewards ``(E, N)`` of a step whose ended episodes are cut off, not finished:
    ``r + gamma V(s_last)`` for each aircraft active during the step, not done by it, in
    an episode that ended (``episode_end (E,)``); ``r`` elsewhere. The transition then
    counts as terminal, so the return is ``r + gamma V(s_last)`` (time-limit bootstrap)."""
    cut = active & ~done & episode_end[:, None]
    return np.where(cut, reward + gamma * last_value, reward).astype(reward.dtype)


def shaping(vector: np.ndarray, active: np.ndarray, cfg: TrainConfig) -> np.ndarray:
    """Trainer-side penalty ``(E, N)`` (float64) for the step taken from observation
    ``vector``: ``time_penalty`` per active aircraft plus, if ``lateral_penalty`` is set,
    ``lateral_penalty * min(|d_center / w|, lateral_cap)`` in phases 1 and 2."""
    pen = cfg.time_penalty * active
    if cfg.lateral_penalty:
        phase = vector[..., 15]
        lateral = np.minimum(np.abs(vector[..., 10].astype(np.float64)), cfg.lateral_cap)
        pen = pen + cfg.lateral_penalty * lateral * ((phase == 1) | (phase == 2)) * active
    return pen


# ============================================================================ validation
def _scores(sims: list[BatchedCorridorSim], obs: list[Observation], actor: Actor,
            device: torch.device, steps: int) -> list[dict[str, float]]:
    """Fly the deterministic policy on each of ``sims`` (no autoreset) from its reset
    observation in ``obs`` for up to ``steps`` steps, all in lockstep with one actor call
    per step (so all the sims need the same number of aircraft per episode); per sim, the
    mean C%, S%, speed (kt), I% and ``score = S + C - 10 I`` over its episodes."""
    live = list(range(len(sims)))
    for _ in range(steps):
        v, nb, m, act = (torch.cat(t) for t in zip(*(obs_tensors(obs[i], device)
                                                     for i in live)))
        env_v = torch.as_tensor(np.concatenate([obs[i].turn_envelope_mps for i in live]),
                                dtype=torch.float32, device=device).flatten()
        cmd = actor.deterministic(v.flatten(0, 1), nb.flatten(0, 1), m.flatten(0, 1), env_v)
        cmd = (cmd.view(*act.shape, 2) * act.unsqueeze(-1)).cpu().numpy().astype(np.float64)
        start = 0
        for i in live:
            n = sims[i].num_envs
            obs[i] = sims[i].step(cmd[start:start + n]).obs
            start += n
        live = [i for i in live if sims[i].active.any() or not sims[i].spawned.all()]
        if not live:
            break
    rows = []
    for sim in sims:
        st = sim.episode_statistics(np.ones(sim.num_envs, dtype=bool))
        out = {
            "C": float(np.nanmean(st["conformance_pct"])),
            "S": float(np.nanmean(st["completion_pct"])),
            "speed_kt": float(np.nanmean(st["avg_speed_kt"])),
            "I": float(np.nanmean(st["intervention_pct"])),
        }
        out["score"] = out["S"] + out["C"] - 10.0 * out["I"]
        rows.append(out)
    return rows


@torch.no_grad()
def validate_policy(actor: Actor, cfg: TrainConfig, device: torch.device,
                    env_config: EnvConfig | None = None, episodes: int | None = None,
                    seed: int | None = None) -> dict[str, float]:
    """Deterministic policy on held-out single-corridor episodes (batched, no autoreset).

    Returns mean C%, S%, average speed (kt), I% and ``score = S + C - 10 I``.
    """
    env_cfg = env_config or cfg.env_config()
    n_ep = episodes or cfg.eval_episodes
    sd = seed if seed is not None else cfg.eval_seed
    sim = BatchedCorridorSim(load_network(cfg.network), cfg.num_agents, n_ep, config=env_cfg,
                             seed=sd, autoreset=False)
    return _scores([sim], [sim.reset(sd)], actor, device, env_cfg.num_steps)[0]


@torch.no_grad()
def held_out_scores(actor: Actor, cfg: TrainConfig, networks: list[Network], num_agents: int,
                    device: torch.device) -> list[dict[str, float]]:
    """The deterministic policy flies one metered episode of ``cfg.transfer_episode_s``
    with ``num_agents`` aircraft on each network, under the training dynamics, seeded by
    ``cfg.transfer_seed``: C%, S%, speed (kt), I% and ``score = S + C - 10 I`` per network."""
    env_cfg = EnvConfig(dynamics=cfg.dynamics(), episode_s=cfg.transfer_episode_s,
                        separation_km=cfg.separation_km, max_neighbors=cfg.max_neighbors,
                        sensing_radius_km=cfg.sensing_radius_km)
    sims = [BatchedCorridorSim(net, num_agents, 1, config=env_cfg, seed=cfg.transfer_seed,
                               autoreset=False) for net in networks]
    return _scores(sims, [sim.reset(cfg.transfer_seed) for sim in sims], actor, device,
                   env_cfg.num_steps)


def validate_transfer(actor: Actor, cfg: TrainConfig, device: torch.device) -> dict[str, float]:
    """Zero-shot validation (:func:`held_out_scores`) on ``cfg.transfer_chains`` held-out
    junction chains with ``cfg.transfer_agents`` aircraft each and ``cfg.transfer_merges``
    held-out merges with ``cfg.transfer_merge_agents`` each
    (:mod:`layered_atm.junction_chains`). Means over all these networks of C%, S%, speed
    (kt), I% and the score; with merges, also ``chains_score``, ``merges_score`` and
    ``merges_I``."""
    chains = held_out_scores(actor, cfg, junction_chains(cfg.transfer_chains, cfg.transfer_seed),
                             cfg.transfer_agents, device)
    merges = (held_out_scores(actor, cfg, junction_merges(cfg.transfer_merges, cfg.transfer_seed),
                              cfg.transfer_merge_agents, device) if cfg.transfer_merges else [])
    rows = chains + merges
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    if merges:
        out.update(chains_score=float(np.mean([r["score"] for r in chains])),
                   merges_score=float(np.mean([r["score"] for r in merges])),
                   merges_I=float(np.mean([r["I"] for r in merges])))
    return out


# ============================================================================ warm start
BC_SEED_OFFSET = 104_729  # the cloning episodes are not the PPO episodes
BC_MSE_SCALE = 0.01  # squared error of the Beta mean, in units of 0.1 of the unit range


def behaviour_clone(actor: Actor, cfg: TrainConfig, device: torch.device) -> dict[str, Any]:
    """Warm-start ``actor`` by cloning the rule-based controller (``bc_*`` fields of
    :class:`TrainConfig`); returns the loss per epoch and the validation afterwards.

    Data: the training distribution (:class:`MixedSim`, own seeds) flown by
    :class:`~controllers.rule_based.RuleBasedController` plus noise, labelled with the
    controller's noise-free command mapped into the actor's unit action space
    (:meth:`Actor.to_unit`), kept inside [0.01, 0.99]. Loss: squared error of the Beta
    mean (per ``BC_MSE_SCALE``) plus ``bc_nll`` x ``-log Beta(x_label)``; Adam on the
    actor only. Each of the ``bc_dagger_rounds`` DAgger rounds then flies fresh episodes
    with the actor's own sampled actions, labels them by the rule, adds them to the data
    and refits on all of it for ``bc_dagger_epochs`` epochs.
    """
    rule = RuleBasedController(cfg.dynamics())
    rng = np.random.default_rng(cfg.seed + BC_SEED_OFFSET)
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed + BC_SEED_OFFSET)
    low, high = np.asarray(actor.mc.action_low), np.asarray(actor.mc.action_high)
    data: dict[str, list[torch.Tensor]] = {"vec": [], "nb": [], "mask": [], "x": []}

    def collect(seed: int, by_actor: bool) -> None:
        """Add ``bc_steps`` steps of fresh episodes, flown by the rule plus noise or by
        the actor's samples, each state labelled by the rule."""
        sim = MixedSim(dataclasses.replace(cfg, seed=seed))
        for _ in range(cfg.bc_steps):
            cmd = np.concatenate([rule.act(o) for o in sim.observations])
            v, nb, m, act = obs_tensors(sim.obs, device)
            env_v = torch.as_tensor(sim.obs["turn_envelope_mps"], dtype=torch.float32,
                                    device=device)
            label = actor.to_unit(torch.as_tensor(cmd, dtype=torch.float32, device=device),
                                  v, env_v)
            for k, t in (("vec", v), ("nb", nb), ("mask", m), ("x", label)):
                data[k].append(t[act])
            if by_actor:
                with torch.no_grad():
                    vf = v.flatten(0, 1)
                    x = actor.dist(vf, nb.flatten(0, 1), m.flatten(0, 1)).sample()
                    flown = actor.to_command(x.clamp(1e-6, 1.0 - 1e-6), vf, env_v.flatten())
                    flown = flown.view(cmd.shape).cpu().numpy().astype(np.float64)
            else:
                flown = cmd + rng.normal(0.0, cfg.bc_noise, cmd.shape) * 0.5 * (high - low)
            sim.step(np.clip(flown, low, high) * sim.obs["active"][..., None])

    optim = torch.optim.Adam(actor.parameters(), lr=cfg.bc_lr)

    def fit(epochs: int) -> list[float]:
        vec, nb, mask, x = (torch.cat(data[k]) for k in ("vec", "nb", "mask", "x"))
        x = x.clamp(0.01, 0.99)
        losses = []
        actor.train()
        for _epoch in range(epochs):
            perm = torch.randperm(len(x), generator=gen).to(device)
            total = 0.0
            for i in range(0, len(x), cfg.bc_minibatch):
                idx = perm[i:i + cfg.bc_minibatch]
                d = actor.dist(vec[idx], nb[idx], mask[idx])
                loss = ((d.mean - x[idx]) ** 2).sum(-1).mean() / BC_MSE_SCALE
                if cfg.bc_nll:
                    loss = loss - cfg.bc_nll * d.log_prob(x[idx]).sum(-1).mean()
                optim.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(actor.parameters(), cfg.max_grad_norm)
                optim.step()
                total += loss.item() * len(idx)
            losses.append(total / len(x))
        actor.eval()
        return losses

    def validation() -> dict[str, Any]:
        out: dict[str, Any] = {"validation_dense": validate_policy(actor, cfg, device)}
        if cfg.select_by == "transfer":
            out["validation_transfer"] = validate_transfer(actor, cfg, device)
        return out

    collect(cfg.seed + BC_SEED_OFFSET, by_actor=False)
    losses = fit(cfg.bc_epochs)
    out: dict[str, Any] = {"samples": sum(len(t) for t in data["x"]), "loss_per_epoch": losses}
    if cfg.bc_dagger_rounds:
        rounds = [{"samples": out["samples"], "loss_per_epoch": losses, **validation()}]
        for r in range(1, cfg.bc_dagger_rounds + 1):
            collect(cfg.seed + BC_SEED_OFFSET + r, by_actor=True)
            rounds.append({"samples": sum(len(t) for t in data["x"]),
                           "loss_per_epoch": fit(cfg.bc_dagger_epochs), **validation()})
        out.update(dagger_rounds=rounds, samples=rounds[-1]["samples"])
        return {**out, **{k: v for k, v in rounds[-1].items() if k.startswith("validation")}}
    return {**out, **validation()}


# ============================================================================ training
LOG_FIELDS = [
    "update", "env_steps", "agent_steps", "time_s", "sps_agent", "lr", "progress",
    "w_separation", "w_collision", "episode_return", "train_C", "train_S", "train_I",
    "train_speed_kt", "episodes", "pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac",
    "explained_var", "val_C", "val_S", "val_I", "val_speed_kt", "val_score",
    "val_paper_C", "val_paper_S", "val_paper_I", "val_paper_speed_kt",
    "val_transfer_C", "val_transfer_S", "val_transfer_I", "val_transfer_speed_kt",
    "val_transfer_score", "best_score",
    # each reward term (weighted, as trained on) per active aircraft-step of the rollout
    *(f"reward/{k}" for k in TERMS), "reward/time_penalty",
]


RECENT_KEYS = ("conformance_pct", "completion_pct", "avg_speed_kt", "intervention_pct",
               "intervention_exact_pct", "episode_return")
# entries of the training state file and their types (module docstring)
TRAIN_STATE_ENTRIES = {
    "update": int, "best_score": float, "elapsed_s": float, "train_config": dict,
    "actor": dict, "critic": dict, "optim": dict, "vnorm": dict, "sim": dict, "rng": dict,
    "losses": list, "recent": dict,
}


def _read_train_state(out: Path) -> dict[str, Any]:
    """The training state in ``out`` (:data:`TRAIN_STATE_FILE`), read without running code
    from it (``weights_only=True``); :class:`ConfigError` naming the file if it is
    missing, unreadable, not a training state, or only the old pickle is there."""
    path = out / TRAIN_STATE_FILE
    if not path.exists():
        if (out / LEGACY_TRAIN_STATE_FILE).exists():
            raise ConfigError(f"--resume: {str(out / LEGACY_TRAIN_STATE_FILE)!r} is in the old "
                              "pickle format, which is never loaded (a pickle can run code); the "
                              "training state format changed: start the run anew with "
                              "--overwrite")
        raise ConfigError(f"--resume: no training state at {path}")
    try:
        st = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ConfigError(f"--resume: training state {str(path)!r} is corrupt or not a "
                          f"training state ({type(exc).__name__}: {first})") from None
    if not isinstance(st, dict) or st.get("format") != TRAIN_STATE_FORMAT \
            or st.get("format_version") != TRAIN_STATE_FORMAT_VERSION:
        raise ConfigError(f"--resume: {str(path)!r} is not a training state of this version "
                          f"(format {TRAIN_STATE_FORMAT!r} version {TRAIN_STATE_FORMAT_VERSION})")
    for k, tp in TRAIN_STATE_ENTRIES.items():
        if not isinstance(st.get(k), tp):
            raise ConfigError(f"--resume: training state {str(path)!r} lacks {k!r} "
                              f"(a {tp.__name__})")
    return st


@dataclass
class TrainResult:
    """What :func:`train` returns: the trained actor, configs and the last log row."""

    actor: Actor
    model_config: ModelConfig
    train_config: TrainConfig
    last_row: dict[str, Any]
    out_dir: Path
    losses: list[dict[str, float]]


def train(cfg: TrainConfig, out_dir: str | Path, resume: bool = False,
          stop_after_updates: int | None = None) -> TrainResult:
    """Train the policy; write checkpoints and logs to ``out_dir``.

    ``resume``: continue from ``out_dir/train_state.pt`` (module docstring) exactly where
    it stopped; :class:`ConfigError` if it is missing, unreadable, from another config, or
    only the old ``train_state.pkl`` is there (never unpickled: start anew).
    ``stop_after_updates``: stop (after checkpointing) once this many updates in total
    are done (used to test interruption and resume).
    """
    cfg.validate()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    set_threads(cfg.torch_threads, cfg.sim_threads)
    device = select_device(cfg.device)
    mc = ModelConfig.from_train_config(cfg)
    E, N, T = cfg.num_envs, cfg.num_agents, cfg.rollout_steps

    # ------------------------------------------------------------------ setup / resume
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    actor, critic = Actor(mc).to(device), Critic(mc).to(device)
    params = list(actor.parameters()) + list(critic.parameters())
    optim = torch.optim.Adam(params, lr=cfg.lr, eps=1e-5)
    vnorm = ValueNorm()
    state_path = out / TRAIN_STATE_FILE
    start_update, best_score, elapsed0 = 0, -math.inf, 0.0
    losses_hist: list[dict[str, float]] = []
    # recent ended episodes (training-env metrics of the log / progress bar)
    recent: dict[str, deque] = {k: deque(maxlen=64) for k in RECENT_KEYS}
    if resume:
        st = _read_train_state(out)
        if st["train_config"] != cfg.to_dict():
            diff = sorted(k for k in cfg.to_dict() if st["train_config"].get(k) != cfg.to_dict()[k])
            raise ConfigError(f"--resume: config differs from the interrupted run in {diff}")
        sim = MixedSim(cfg)
        try:
            actor.load_state_dict(st["actor"])
            critic.load_state_dict(st["critic"])
            optim.load_state_dict(st["optim"])
            vnorm.mean, vnorm.var, vnorm.count = (float(st["vnorm"][k])
                                                  for k in ("mean", "var", "count"))
            sim.load_state_dict(_arrays(st["sim"]))
            for k in RECENT_KEYS:
                recent[k].extend(_arrays(st["recent"][k]))
            _set_rng_state(st["rng"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else ""
            raise ConfigError(f"--resume: training state {str(state_path)!r} does not fit this "
                              f"run ({type(exc).__name__}: {first})") from None
        start_update, best_score, elapsed0 = st["update"], st["best_score"], st["elapsed_s"]
        losses_hist = st["losses"]
        _truncate_csv(out / "progress.csv", start_update)
    else:
        (out / LEGACY_TRAIN_STATE_FILE).unlink(missing_ok=True)  # a new run replaces the old
        if cfg.bc_steps:
            bc = behaviour_clone(actor, cfg, device)
            (out / "behaviour_cloning.json").write_text(_json(bc))
        sim = MixedSim(cfg)
        with open(out / "progress.csv", "w", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writeheader()
    (out / "train_config.json").write_text(_json(cfg.to_dict()))
    tb = _tensorboard(out) if cfg.tensorboard else None
    num_updates = cfg.num_updates
    stop = num_updates if stop_after_updates is None else min(num_updates, stop_after_updates)
    bar = None
    if cfg.progress_bar:
        from tqdm import tqdm

        bar = tqdm(total=num_updates * cfg.batch_steps, initial=start_update * cfg.batch_steps,
                   unit="step", dynamic_ncols=True)

    # rollout storage (time, env, agent)
    K = cfg.max_neighbors
    b_vec = torch.zeros((T, E, N, OBS_DIM), device=device)
    b_nb = torch.zeros((T, E, N, K, NEIGHBOR_DIM), device=device)
    b_mask = torch.zeros((T, E, N, K), dtype=torch.bool, device=device)
    b_act = torch.zeros((T, E, N), dtype=torch.bool, device=device)
    b_x = torch.zeros((T, E, N, 2), device=device)
    b_label = torch.zeros((T, E, N, 2), device=device) if cfg.bc_coef else None
    b_logp = torch.zeros((T, E, N), device=device)
    b_time = torch.zeros((T, E), device=device)
    b_val = np.zeros((T, E, N), dtype=np.float32)
    b_rew = np.zeros((T, E, N), dtype=np.float32)
    b_term = np.zeros((T, E, N), dtype=np.float32)  # 1 when the agent's trajectory ends at t

    rule = RuleBasedController(cfg.dynamics()) if cfg.bc_coef else None
    t_start = time.time()
    row: dict[str, Any] = {}
    for update in range(start_update, stop):
        progress = update / num_updates
        sim.set_training_progress(progress)
        lr = cfg.lr * (1.0 - progress) if cfg.anneal_lr else cfg.lr
        for g in optim.param_groups:
            g["lr"] = lr

        # ------------------------------------------------------------ rollout
        actor.eval()
        critic.eval()
        term_sum = dict.fromkeys((*TERMS, "time_penalty"), 0.0)
        with torch.no_grad():
            for t in range(T):
                pre = sim.obs  # observation the action is taken from
                v, nb, m, act = obs_tensors(pre, device)
                b_vec[t], b_nb[t], b_mask[t], b_act[t] = v, nb, m, act
                b_time[t] = tf = torch.as_tensor(sim.time_frac, device=device)
                d = actor.dist(v.flatten(0, 1), nb.flatten(0, 1), m.flatten(0, 1))
                x = d.sample().clamp(1e-6, 1.0 - 1e-6)
                b_x[t] = x.view(E, N, 2)
                b_logp[t] = d.log_prob(x).sum(-1).view(E, N)
                b_val[t] = vnorm.denormalize(critic(v, nb, m, act, tf).cpu().numpy())
                env_v = torch.as_tensor(pre["turn_envelope_mps"], dtype=torch.float32,
                                        device=device).flatten()
                cmd = actor.to_command(x, v.flatten(0, 1), env_v).view(E, N, 2)
                cmd = cmd * act.unsqueeze(-1)
                if b_label is not None:  # the rule-based controller's command, as a label
                    rule_cmd = np.concatenate([rule.act(o) for o in sim.observations])
                    b_label[t] = actor.to_unit(torch.as_tensor(rule_cmd, dtype=torch.float32,
                                                               device=device), v,
                                               env_v.view(E, N))
                rew, done, ep_end, stats_list, sums = sim.step(
                    cmd.cpu().numpy().astype(np.float64))
                pen = shaping(pre["vector"], pre["active"], cfg)
                b_rew[t] = rew - pen
                for k, total in sums.items():
                    term_sum[k] += total
                term_sum["time_penalty"] -= float(pen.sum())
                b_term[t] = done | ep_end[:, None]
                if cfg.bootstrap_time_limit and ep_end.any():
                    fv, fnb, fm, fact = obs_tensors(sim.final_obs, device)
                    v_last = vnorm.denormalize(critic(fv, fnb, fm, fact, tf).cpu().numpy())
                    b_rew[t] = bootstrap_truncated(b_rew[t], act.cpu().numpy(), done, ep_end,
                                                   v_last, cfg.gamma)
                for est in stats_list:
                    for k, a in est.items():
                        recent[k].append(a)
            v, nb, m, act = obs_tensors(sim.obs, device)
            tf = torch.as_tensor(sim.time_frac, device=device)
            next_val = vnorm.denormalize(critic(v, nb, m, act, tf).cpu().numpy())

        # ------------------------------------------------------------ GAE (per agent)
        active_np = b_act.cpu().numpy()
        adv = np.zeros((T, E, N), dtype=np.float32)
        last = np.zeros((E, N), dtype=np.float32)
        for t in reversed(range(T)):
            nv = next_val if t == T - 1 else b_val[t + 1]
            nonterm = 1.0 - b_term[t]
            delta = b_rew[t] + cfg.gamma * nv * nonterm - b_val[t]
            last = delta + cfg.gamma * cfg.gae_lambda * nonterm * last
            last = np.where(active_np[t], last, 0.0).astype(np.float32)
            adv[t] = last
        ret = adv + b_val
        vnorm.update(ret[active_np])
        t_adv = torch.as_tensor(adv, device=device)
        t_ret_n = torch.as_tensor(vnorm.normalize(ret), dtype=torch.float32, device=device)

        # ------------------------------------------------------------ PPO update
        actor.train()
        critic.train()
        G = T * E  # groups of N agents (one episode at one time step)
        f_vec, f_nb, f_mask, f_act = (b_vec.flatten(0, 1), b_nb.flatten(0, 1), b_mask.flatten(0, 1),
                                      b_act.flatten(0, 1))
        f_time = b_time.flatten(0, 1)
        f_label = b_label.flatten(0, 1) if b_label is not None else None
        f_x, f_logp, f_adv, f_ret = (b_x.flatten(0, 1), b_logp.flatten(0, 1), t_adv.flatten(0, 1),
                                     t_ret_n.flatten(0, 1))
        mb = G // cfg.num_minibatches
        stats = {"pg_loss": [], "v_loss": [], "entropy": [], "approx_kl": [], "clipfrac": []}
        for _epoch in range(cfg.update_epochs):
            perm = torch.randperm(G, device=device)
            kl_stop = False
            for i in range(cfg.num_minibatches):
                idx = perm[i * mb:(i + 1) * mb]
                a_mask = f_act[idx]
                if not a_mask.any():
                    continue
                sel = a_mask.reshape(-1)
                vv, nn_, mm = f_vec[idx], f_nb[idx], f_mask[idx]
                d = actor.dist(vv.flatten(0, 1)[sel], nn_.flatten(0, 1)[sel], mm.flatten(0, 1)[sel])
                logp = d.log_prob(f_x[idx].flatten(0, 1)[sel]).sum(-1)
                ent = d.entropy().sum(-1)
                old = f_logp[idx].reshape(-1)[sel]
                a = f_adv[idx].reshape(-1)[sel]
                a = (a - a.mean()) / (a.std() + 1e-8)
                log_ratio = logp - old
                ratio = log_ratio.exp()
                clipped = ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)
                pg = torch.max(-a * ratio, -a * clipped).mean()
                value = critic(vv, nn_, mm, a_mask, f_time[idx]).reshape(-1)[sel]
                v_loss = 0.5 * ((value - f_ret[idx].reshape(-1)[sel]) ** 2).mean()
                loss = pg - cfg.ent_coef * ent.mean() + cfg.vf_coef * v_loss
                if f_label is not None:
                    imitation = ((d.mean - f_label[idx].flatten(0, 1)[sel]) ** 2).sum(-1).mean()
                    loss = loss + cfg.bc_coef * imitation / BC_MSE_SCALE
                if update < cfg.critic_warmup_updates:  # the actor waits for the critic
                    loss = cfg.vf_coef * v_loss
                optim.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                optim.step()
                with torch.no_grad():
                    kl = ((ratio - 1) - log_ratio).mean().item()
                    stats["pg_loss"].append(pg.item())
                    stats["v_loss"].append(v_loss.item())
                    stats["entropy"].append(ent.mean().item())
                    stats["approx_kl"].append(kl)
                    clipfrac = ((ratio - 1).abs() > cfg.clip_coef).float().mean().item()
                    stats["clipfrac"].append(clipfrac)
                if cfg.target_kl is not None and kl > cfg.target_kl:
                    kl_stop = True
                    break
            if kl_stop:
                break
        mean_stats = {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}
        losses_hist.append(mean_stats)
        y, pred = ret[active_np], b_val[active_np]
        expl = float(1 - np.var(y - pred) / np.var(y)) if y.size and np.var(y) > 0 else float("nan")

        # ------------------------------------------------------------ log, validate, checkpoint
        n_done = update + 1
        elapsed = elapsed0 + time.time() - t_start
        w = sim.weights
        row = {k: "" for k in LOG_FIELDS}
        row.update(update=n_done, env_steps=n_done * cfg.batch_steps,
                   agent_steps=n_done * cfg.batch_steps * N, time_s=round(elapsed, 2),
                   sps_agent=round(n_done * cfg.batch_steps * N / max(elapsed, 1e-9)), lr=lr,
                   progress=round(progress, 5), w_separation=w.separation, w_collision=w.collision,
                   explained_var=expl, **mean_stats)
        n_act = max(int(active_np.sum()), 1)
        row.update({f"reward/{k}": v / n_act for k, v in term_sum.items()})
        if recent["completion_pct"]:
            cat = {k: np.concatenate(list(v))[-cfg.log_window_episodes:] for k, v in recent.items()}
            row.update(episode_return=float(np.nanmean(cat["episode_return"])),
                       train_C=float(np.nanmean(cat["conformance_pct"])),
                       train_S=float(np.nanmean(cat["completion_pct"])),
                       train_I=float(np.nanmean(cat["intervention_pct"])),
                       train_speed_kt=float(np.nanmean(cat["avg_speed_kt"])),
                       episodes=len(cat["completion_pct"]))
        is_last = n_done == num_updates
        if n_done % cfg.eval_every == 0 or is_last:
            actor.eval()
            val = validate_policy(actor, cfg, device)
            valp = validate_policy(actor, cfg, device, env_config=cfg.env_config(plain=True))
            row.update(val_C=val["C"], val_S=val["S"], val_I=val["I"], val_speed_kt=val["speed_kt"],
                       val_score=val["score"], val_paper_C=valp["C"], val_paper_S=valp["S"],
                       val_paper_I=valp["I"], val_paper_speed_kt=valp["speed_kt"])
            # the score counts only once the curriculum has reached its final weights
            final = progress >= max(cfg.collision_window[1], 0.0) - 1e-9
            metrics = {"update": n_done, "env_steps": n_done * cfg.batch_steps,
                       "validation_dense": val, "validation_paper": valp}
            score = val["score"]
            if cfg.select_by == "transfer" and (final or is_last):
                valt = validate_transfer(actor, cfg, device)
                row.update(val_transfer_C=valt["C"], val_transfer_S=valt["S"],
                           val_transfer_I=valt["I"], val_transfer_speed_kt=valt["speed_kt"],
                           val_transfer_score=valt["score"])
                metrics["validation_transfer"] = valt
                score = valt["score"]
            if score > best_score and final or (is_last and best_score == -math.inf):
                best_score = score
                save_policy_checkpoint(out / "best.pt", actor, mc, cfg, metrics)
        row["best_score"] = best_score if math.isfinite(best_score) else ""
        with open(out / "progress.csv", "a", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writerow(row)
        if tb is not None:
            for k, v in row.items():
                if k != "update" and isinstance(v, (int, float)) and not isinstance(v, bool):
                    tb.add_scalar(k, v, n_done * cfg.batch_steps)
            for name, val_w in w.as_dict().items():
                tb.add_scalar(f"curriculum/{name}", val_w, n_done * cfg.batch_steps)
        if bar is not None:
            bar.update(cfg.batch_steps)
            bar.set_postfix(ret=_fmt(row["episode_return"]), C=_fmt(row["train_C"]),
                            S=_fmt(row["train_S"]), I=_fmt(row["train_I"], 2), refresh=False)
        if n_done % cfg.checkpoint_every == 0 or is_last or n_done == stop:
            save_policy_checkpoint(out / "last.pt", actor, mc, cfg, {"update": n_done})
            state = {
                "format": TRAIN_STATE_FORMAT, "format_version": TRAIN_STATE_FORMAT_VERSION,
                "update": n_done, "best_score": best_score, "elapsed_s": elapsed,
                "train_config": cfg.to_dict(), "actor": actor.state_dict(),
                "critic": critic.state_dict(), "optim": optim.state_dict(),
                "vnorm": {"mean": vnorm.mean, "var": vnorm.var, "count": vnorm.count},
                "sim": _tensors(sim.state_dict()), "rng": _rng_state(), "losses": losses_hist,
                "recent": {k: _tensors(list(v)) for k, v in recent.items()},
            }
            tmp = state_path.with_suffix(state_path.suffix + ".tmp")
            torch.save(state, tmp)
            os.replace(tmp, state_path)
    if bar is not None:
        bar.close()
    if tb is not None:
        tb.close()
    actor.eval()
    return TrainResult(actor, mc, cfg, row, out, losses_hist)


# ============================================================================ small utils
def _fmt(v: Any, nd: int = 1) -> str:
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def _json(d: dict[str, Any]) -> str:
    import json

    return json.dumps(d, indent=2, sort_keys=True, default=float)


def _truncate_csv(path: Path, upto_update: int) -> None:
    """Keep the header and the rows of updates <= ``upto_update`` (resume continuity)."""
    if not path.exists():
        with open(path, "w", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writeheader()
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("update") and int(r["update"]) <= upto_update]
    with open(path, "w", newline="") as f:
        wr = csv.DictWriter(f, LOG_FIELDS)
        wr.writeheader()
        wr.writerows(rows)


def _tensorboard(out: Path):  # noqa: ANN202 - SummaryWriter or None
    """TensorBoard writer if tensorboard is installed (optional dependency)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # pragma: no cover - tensorboard not installed
        return None
    return SummaryWriter(str(out / "tb"))
