"""Every setting of a training run: :class:`TrainConfig`, saved with each checkpoint.

One config per layer, each declared once where the layer lives:

* ``env`` - :class:`layered_atm.config.EnvConfig`, the training episodes (dynamics,
  episode length, separation, sensing); its ``single`` is the dense randomization
  (:data:`DENSE_SINGLE` by default);
* ``plain_single`` - the :class:`~layered_atm.config.SingleCorridorRandomization` of
  the other (plain) episodes, the paper's Table I ranges by default; they are ``env``
  with this randomization instead of its own (:attr:`TrainConfig.plain_env`);
* ``reward`` - :class:`layered_atm.rewards.RewardConfig`;
* ``curriculum`` - :class:`layered_atm.rewards.CurriculumSchedule` (its ``final`` the
  :class:`~layered_atm.rewards.RewardWeights` reached at the end; by default with a
  time penalty of 0.3 per aircraft-step, :func:`_training_curriculum`): the reward
  trained on is the simulator's, term for term as logged;
* ``model`` - :class:`controllers.model.ModelSettings`;
* ``off_nominal`` - :class:`OffNominalTraining`: a share of the episodes flown in an
  off-nominal world (sensing errors, wind, command delay, non-cooperative neighbours),
  the others nominal (:attr:`TrainConfig.env_groups`);

and flat fields for the run, the PPO algorithm, the behaviour-cloning warm start, and
validation, checkpoints and logs.

Files (YAML, ``train_config.json``, checkpoints) hold the nested mapping of
:meth:`TrainConfig.to_dict`. :meth:`TrainConfig.from_dict` reads one: a field not given
keeps its default, and a nested mapping overrides the default of the group it names,
field by field (``env: {single: {spawn_gap_km_min: 0.05}}`` keeps the rest of the dense
randomization; ``curriculum: {final: {goal: 40}}`` the other final weights). A
``dynamics`` mapping with a ``profile`` starts from that profile's limits
(:meth:`~layered_atm.config.DynamicsConfig.from_profile`), so ``env: {dynamics:
{profile: authors_code}}`` trains under the authors' dynamics.

Checks: every field against its declared type and the bounds declared with
:func:`~layered_atm.validation.spec` (messages name the field by its dotted path,
``env.dynamics.dt_s=-1 must be > 0``), then each group's own ``validate()`` (its
messages named by the group's path too), then the checks that span fields.

Units: distances km, speeds kt, times s (as in :mod:`layered_atm.config`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from controllers.model import ModelConfig, ModelSettings, plain_data
from layered_atm.actuation import ActuationConfig
from layered_atm.config import DynamicsConfig, EnvConfig, SingleCorridorRandomization
from layered_atm.noncooperative import NonCooperativeConfig
from layered_atm.perception import PerceptionConfig
from layered_atm.rewards import CurriculumSchedule, RewardConfig, RewardWeights
from layered_atm.validation import ConfigError, build, check_fields, spec
from layered_atm.wind import WindConfig
from safety.barriers import BARRIERS

T = TypeVar("T")
GROUP_SEED_OFFSET = 7919  # each group of training episodes has its own generator
SEED_MAX = 2**32 - 1  # numpy's global seeding

# Training randomization (the dense variant): queue gaps down to 0.3 km, initial speeds
# 60-175 kt, 20% of aircraft limited to 140 kt, heading offsets up to 90 deg (turns onto
# the axis), and a goal 0.5-1.25 km past the exit at up to 45 deg off the axis whose
# heading turns twice that, +-15 deg: a junction's geometry, so that the policy learns
# to slow down before the turn that follows a corridor.
DENSE_SINGLE = SingleCorridorRandomization(
    spawn_gap_km_min=0.3,
    spawn_gap_km_max=1.7,
    initial_speed_kt_min=60.0,
    initial_speed_kt_max=175.0,
    slow_share=0.2,
    slow_v_max_kt=140.0,
    heading_offset_deg_max=90.0,
    goal_angle_deg_max=45.0,
    goal_offset_km_min=0.5,
    goal_heading_turn_ratio=2.0,
    goal_heading_jitter_deg=15.0,
)


def _training_env() -> EnvConfig:
    """The paper's Table I single corridor with the dense randomization."""
    return EnvConfig(single=DENSE_SINGLE)


def _training_curriculum() -> CurriculumSchedule:
    """The default curriculum with a time penalty of 0.3 per active aircraft-step
    (``final.time_penalty``): the simulator's progress terms pay per distance flown, so
    without it flying slowly costs nothing but discounting (observed: the queue slows to
    ~70 kt and times out once the separation penalty ramps in).

    ``final.lateral`` stays 0 (tried 1.0 and 0.3, see ``docs/policy.md``): it prices the
    distance from the corridor axis in phases 1 and 2, capped at ``reward.lateral_cap``
    widths, because the alignment term saturates at the wall, so once outside the
    corridor there is no gradient back into it (observed: the policy flies the corridor
    length parallel to it, outside the walls, straight at an off-axis goal)."""
    return CurriculumSchedule(final=RewardWeights(time_penalty=0.3))


@dataclass(frozen=True)
class OffNominalTraining:
    """The off-nominal world of a share ``share`` of the training episodes: ``env`` with
    these ``perception``, ``wind``, ``actuation`` and ``noncooperative`` parts
    (:mod:`layered_atm.perception`, :mod:`~layered_atm.wind`,
    :mod:`~layered_atm.actuation`, :mod:`~layered_atm.noncooperative`). Per-episode
    variety comes from the parts themselves (the wind's ``speed_spread_kt`` and
    ``from_deg_spread``, the non-cooperative ``episode_share``). Off (share 0) by
    default. Non-cooperative aircraft are left out of the policy's loss: their executed
    command is not the policy's."""

    share: float = spec(0.0, ge=0.0, le=1.0)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    actuation: ActuationConfig = field(default_factory=ActuationConfig)
    noncooperative: NonCooperativeConfig = field(default_factory=NonCooperativeConfig)

    def applied_to(self, env: EnvConfig) -> EnvConfig:
        """``env`` in this off-nominal world."""
        return dataclasses.replace(
            env,
            perception=self.perception,
            wind=self.wind,
            actuation=self.actuation,
            noncooperative=self.noncooperative,
        )

    def validate(self) -> None:
        check_fields(self)
        self.applied_to(EnvConfig()).validate()


@dataclass
class TrainConfig:
    """Every setting of a training run (module docstring).

    Steps: ``total_steps`` counts environment steps summed over the parallel episodes
    (one batched simulator step = ``num_envs`` environment steps = ``num_envs *
    num_agents`` agent-steps).
    """

    # --- run
    seed: int = spec(1, ge=0, le=SEED_MAX)
    total_steps: int = spec(4_000_000, ge=1)
    torch_threads: int = spec(1, ge=1)  # 1: on 2 shared cores, 2 threads run ~50x slower
    # torch threads for the batched updates (PPO epochs, behaviour-cloning fits), which run
    # while the simulator waits; None: torch_threads
    update_threads: int | None = spec(None, ge=1)
    sim_threads: int = spec(1, ge=1)  # kept for old configs; the sim kernels run on 1 thread
    device: str = spec("auto", choices=("auto", "cpu", "cuda"))  # auto: cuda if available
    # rollouts sample from the Beta of the compiled forward pass (controllers.fast_actor,
    # one thread; on the cpu device) instead of the torch actor's: the same distribution
    # to float32 rounding, its forward pass 2-5x faster (the rollout about a tenth);
    # False: the torch actor, as the earlier trainer did
    fast_rollouts: bool = True
    # --- environment: `num_envs` single-corridor episodes of `num_agents` aircraft each
    network: str = spec("single", choices=("single",))  # the policy trains on one corridor
    num_agents: int = spec(5, ge=1)
    num_envs: int = spec(256, ge=1)
    env: EnvConfig = field(default_factory=_training_env)
    # share of the episodes drawn from `env.single`; the rest from `plain_single`
    dense_share: float = spec(0.5, ge=0.0, le=1.0)
    plain_single: SingleCorridorRandomization = field(default_factory=SingleCorridorRandomization)
    off_nominal: OffNominalTraining = field(default_factory=OffNominalTraining)
    # the safety filter in the loop ("cbf": safety.CBFFilter with the defaults of the
    # run's dynamics profile): the executed command is the filtered one (the filter is
    # part of the environment the policy acts in) and the correction's size is the
    # reward term filter_correction (weight curriculum.final.filter_correction)
    filter: str = spec("none", choices=("none", "cbf"))
    # its evasion rule where the QP cannot certify separation (safety.CBFConfig.evasion)
    # and when that rule replaces the QP's command (safety.CBFConfig.evade_trigger); the
    # fine-tuning configs fly bearing and condition
    filter_evasion: str = spec("bearing", choices=("bearing", "predictive"))
    filter_evade_trigger: str = spec("condition", choices=("condition", "safe_set"))
    # its decay rate (safety.CBFConfig.gamma; None: the profile's default for the training
    # world, 1 in the nominal one under paper)
    filter_gamma: float | None = spec(None, gt=0, le=1)
    # its separation barrier (safety.CBFConfig.barrier; None: the profile's default)
    filter_barrier: str | None = spec(None, choices=(None, *BARRIERS))
    # --- reward and curriculum (final weights; separation ramps, collision last)
    reward: RewardConfig = field(default_factory=RewardConfig)
    curriculum: CurriculumSchedule = field(default_factory=_training_curriculum)
    # --- model
    model: ModelSettings = field(default_factory=ModelSettings)
    # --- PPO
    rollout_steps: int = spec(32, ge=1)
    gamma: float = spec(0.99, ge=0.0, le=1.0)
    gae_lambda: float = spec(0.95, ge=0.0, le=1.0)
    lr: float = spec(5e-4, gt=0)
    anneal_lr: bool = True
    update_epochs: int = spec(3, ge=1)
    num_minibatches: int = spec(4, ge=1)
    clip_coef: float = spec(0.2, gt=0)
    vf_coef: float = spec(0.5, ge=0)
    ent_coef: float = spec(0.003, ge=0)
    max_grad_norm: float = spec(0.5, gt=0)
    target_kl: float | None = spec(None, gt=0)  # None: no early stop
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
    # `bc_target: init_policy` takes the labels from the actor of `init_policy` instead
    # (its Beta mean, frozen): an anchor that keeps a fine-tune near where it started.
    # `bc_teacher_braking_bound` keeps the rule-based controller's braking bound of car
    # following in the teacher (controllers.rule_based); off (the default), the teacher
    # follows the proportional gap law alone: a clone of the teacher with the bound (the
    # policy PPO starts from) brakes early behind every slower leader, and PPO never wins
    # the speed back (docs/policy.md, retrainings).
    bc_steps: int = spec(0, ge=0)
    bc_noise: float = spec(0.3, ge=0)
    bc_epochs: int = spec(10, ge=1)
    bc_minibatch: int = spec(512, ge=1)
    bc_lr: float = spec(1e-3, gt=0)
    bc_nll: float = spec(0.0, ge=0)
    critic_warmup_updates: int = spec(0, ge=0)
    bc_dagger_rounds: int = spec(0, ge=0)
    bc_dagger_epochs: int = spec(10, ge=1)
    bc_coef: float = spec(0.0, ge=0)
    bc_teacher_braking_bound: bool = False
    bc_target: str = spec("rule", choices=("rule", "init_policy"))
    # --- fine-tuning: start from the actor of `init_policy` (a shipped name or a checkpoint
    # path) instead of a fresh or behaviour-cloned one; its architecture must be the one
    # `model` describes (reflection symmetry aside: the run trains the plain network, which
    # `python -m controllers.symmetrize` makes symmetric again); behaviour cloning is then
    # skipped. None: start anew.
    init_policy: str | None = None
    # --- validation, checkpoints, logs
    eval_every: int = spec(10, ge=1)
    eval_episodes: int = spec(64, ge=1)
    eval_seed: int = spec(10_000, ge=0, le=SEED_MAX)
    # best.pt is chosen by "dense": the selection score S + C - 10 I
    # (layered_atm.metrics.selection_score) on the dense single-corridor set, or by
    # "transfer": the same score, zero-shot on `transfer_chains` held-out junction chains
    # (layered_atm.junction_chains, drawn from `transfer_seed`; not the paper's networks)
    # with `transfer_agents` metered aircraft each, and `transfer_merges` held-out merges
    # (junction_merges, same seed) with `transfer_merge_agents` each: the chains have no
    # merge, so without merges the score cannot see I% at converging traffic. Transfer
    # validation runs only once the curriculum has reached its final weights (when
    # best.pt can be chosen).
    select_by: str = spec("dense", choices=("dense", "transfer"))
    transfer_chains: int = spec(8, ge=1)
    transfer_agents: int = spec(10, ge=1)
    transfer_merges: int = spec(0, ge=0)
    transfer_merge_agents: int = spec(20, ge=1)
    transfer_episode_s: float = spec(400.0, gt=0)
    transfer_seed: int = spec(20_000, ge=0, le=SEED_MAX)
    checkpoint_every: int = spec(20, ge=1)
    log_window_episodes: int = spec(512, ge=1)  # training metrics: mean over the last ended
    tensorboard: bool = True
    progress_bar: bool = True

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad field (module docstring):
        declared type and bounds, each group's own checks, then the checks across fields."""
        check_fields(self)
        for f in dataclasses.fields(self):
            group = getattr(self, f.name)
            if dataclasses.is_dataclass(group) and hasattr(group, "validate"):
                _named(f.name, type(group), group.validate)
        if (self.num_envs * self.rollout_steps) % self.num_minibatches:
            raise ConfigError("num_envs * rollout_steps must be divisible by num_minibatches")
        if self.bc_target == "init_policy" and not self.init_policy:
            raise ConfigError("bc_target='init_policy' needs init_policy (the policy to anchor to)")

    @property
    def plain_env(self) -> EnvConfig:
        """The environment of the plain episodes: ``env`` with ``plain_single``."""
        return dataclasses.replace(self.env, single=self.plain_single)

    @property
    def model_config(self) -> ModelConfig:
        """The model this run trains: ``model`` under ``env.dynamics``."""
        return ModelConfig.from_settings(self.model, self.env.dynamics)

    @property
    def env_groups(self) -> tuple[tuple[EnvConfig, int, int], ...]:
        """The training episodes as ``(environment, episodes, seed offset)`` groups,
        empty ones left out: dense and plain nominal, then dense and plain off-nominal.
        ``off_nominal.share`` of the episodes are off-nominal; within the nominal and
        the off-nominal ones, ``dense_share`` are dense. Seed offsets 0, 7919, 2 x 7919
        and 3 x 7919 (the run's ``seed`` plus the offset seeds the group)."""
        n_off = int(round(self.off_nominal.share * self.num_envs))
        n_nom = self.num_envs - n_off
        dense_nom = int(round(self.dense_share * n_nom))
        dense_off = int(round(self.dense_share * n_off))
        off_env = self.off_nominal.applied_to(self.env)
        groups = (
            (self.env, dense_nom, 0),
            (self.plain_env, n_nom - dense_nom, GROUP_SEED_OFFSET),
            (off_env, dense_off, 2 * GROUP_SEED_OFFSET),
            (
                dataclasses.replace(off_env, single=self.plain_single),
                n_off - dense_off,
                3 * GROUP_SEED_OFFSET,
            ),
        )
        return tuple(g for g in groups if g[1])

    @property
    def batch_steps(self) -> int:
        """Environment steps per update."""
        return self.num_envs * self.rollout_steps

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // self.batch_steps)

    def to_dict(self) -> dict[str, Any]:
        """The nested mapping of every field (pairs as lists)."""
        return plain_data(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Any) -> TrainConfig:  # noqa: ANN401
        """A validated config from a nested mapping (a YAML file, :meth:`to_dict`; see
        the module docstring)."""
        if not isinstance(data, dict):
            raise ConfigError(f"training config must be a mapping, got {type(data).__name__}")
        return _build_over(cls, data, "", cls())


# layered_atm.config's own checks name fields as an EnvConfig sees them
# (``separation_km``, ``dynamics.dt_s``, ``single.slow_share``): the part of the path
# those names already carry, per config class
_OWN_PREFIX = {
    DynamicsConfig: "dynamics.",
    SingleCorridorRandomization: "single.",
    PerceptionConfig: "perception.",
    WindConfig: "wind.",
    ActuationConfig: "actuation.",
    NonCooperativeConfig: "noncooperative.",
}


def _named(path: str, cls: type, check: Callable[[], T]) -> T:
    """``check()``, with a :class:`ConfigError` of the ``cls`` config at ``path`` named by
    that path: a message that does not name it yet (one of the config's own
    ``validate()``, not of :func:`build`) gets the path in front of its field names."""
    try:
        return check()
    except ConfigError as exc:
        msg = str(exc)
        if not path or msg.startswith((path, f"unknown {path} ")):
            raise
        own = _OWN_PREFIX.get(cls)
        msg = msg.replace(own, f"{path}.") if own else f"{path}.{msg}"
        raise ConfigError(msg) from None


def _build_over(cls: type[T], data: Any, path: str, base: T) -> T:  # noqa: ANN401
    """:func:`build` of ``cls`` at ``path`` from ``data`` over ``base``, where a nested
    mapping overrides ``base``'s own value of that field (not the class default), a
    dynamics mapping with a ``profile`` starts from the profile's limits, and each
    group's messages are named by its path (:func:`_named`)."""
    if isinstance(data, dict):
        data = dict(data)
        for key, value in data.items():
            sub = getattr(base, key, None)
            if not (isinstance(value, dict) and dataclasses.is_dataclass(sub)):
                continue
            name = f"{path}.{key}" if path else key
            if isinstance(sub, DynamicsConfig) and "profile" in value:
                sub = _named(
                    name, DynamicsConfig, lambda v=value: DynamicsConfig.from_profile(v["profile"])
                )
            data[key] = _build_over(type(sub), value, name, sub)
    return _named(path, cls, lambda: build(cls, data, path, base=base))
