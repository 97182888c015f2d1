"""Trials: specs, deterministic seeds, lockstep runner, serial / process-pool / Ray execution.

A :class:`TrialSpec` fully determines one evaluation episode; its seed is derived from
``(base seed, aircraft count, trial index)`` with :class:`numpy.random.SeedSequence`, so a
trial gives the same numbers whether it runs serially, on a local process pool or on a
Ray cluster, and whatever other trials run with it.

Lockstep. Trials whose specs differ only in per-trial fields (:func:`group_key`: the same
scenario, aircraft count, controller, dynamics, traffic and episode length; trial index,
seed, number of slow aircraft, filter, NMAC distance and episode folder may differ) fly
together as the episodes of one simulator (:func:`run_group`,
:func:`layered_atm.rollout.run_episodes`): one policy call per step for all of them and
one call of each filter for those that have it, each episode planned from its own seed.
:func:`lockstep_chunks` cuts each group into chunks of at most :data:`LOCKSTEP_MAX_TRIALS`
trials (and :data:`LOCKSTEP_MAX_AIRCRAFT_STEPS` aircraft-steps, which bounds a chunk's
memory), and into at least as many chunks in all as there are workers; the chunks are
what the serial loop, the process pool and Ray run. A trial's numbers are those it gives
alone (bit for bit; the learned policy runs through the compiled fast path,
:class:`~controllers.fast_actor.FastPolicy`, whose commands do not depend on the
batch); its ``wall_s`` is its chunk's wall time divided by the chunk's trials.

Results are kept one file per trial under ``DIR/trials/`` (written atomically: temporary
file + :func:`os.replace`); a run that is interrupted and started again skips every trial
whose file exists and whose spec matches.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import math
import multiprocessing as mp
import os
import signal
import sys
import tempfile
import threading
import time
import typing
import warnings
import zipfile
import zlib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from controllers.checkpoint import SHIPPED
from controllers.fast_actor import FastPolicy
from controllers.policy import load_policy
from controllers.rule_based import RuleBasedController
from experiments.eval_config import flow_config, off_nominal_parts
from layered_atm import Stack
from layered_atm.config import SPAWN_LOOKAHEAD_S, DynamicsConfig, EnvConfig, TrafficConfig
from layered_atm.flow_metrics import corridor_conformance, flow_metrics, route_statistics
from layered_atm.metrics import EpisodeRecord, episode_metrics
from layered_atm.network import NetworkWarning, load_network
from layered_atm.rollout import run_episodes
from layered_atm.traffic import plan_episodes
from layered_atm.validation import ConfigError
from safety import CBFConfig, CBFFilter, MVPConfig, MVPFilter
from safety.cbf_filter import default_barrier, manoeuvre_error_m

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CHECKPOINT = ROOT / "controllers" / "checkpoints" / "default.pt"
# a lockstep chunk: at most 50 trials (the paper's count per aircraft number) and 4 M
# aircraft-steps (about 260 MB of per-step records at 64 B each)
LOCKSTEP_MAX_TRIALS = 50
LOCKSTEP_MAX_AIRCRAFT_STEPS = 4_000_000

BARRIER_WRITTEN_BEFORE = "closest_approach"
"""The ``filter_barrier`` of a trial or run stored before the field existed (the barrier
its ``cbf`` filter flew), and the one recorded for a run without the ``cbf`` filter
(where it is unused); a ``cbf`` run that names none takes its dynamics profile's,
:func:`safety.cbf_filter.default_barrier`."""


def run_barrier(filter_name: str, dynamics: str, named: str | None) -> str:
    """The ``filter_barrier`` a run records: the one ``named`` (``--filter-barrier``), else
    for a ``cbf`` run its dynamics profile's, for any other :data:`BARRIER_WRITTEN_BEFORE`
    (unused)."""
    if named:
        return named
    return default_barrier(dynamics) if filter_name == "cbf" else BARRIER_WRITTEN_BEFORE


# Paper Table II: 50 trials for 10-30 aircraft, 10 for 40.
def paper_trials(agents: int) -> int:
    return 10 if agents >= 40 else 50


# what a stored spec written before these fields flew
WRITTEN_BEFORE = {"evasion": "bearing", "evade_trigger": "condition", "spawn_lookahead_s": 0.0}
GAMMA_WRITTEN_BEFORE = {"paper": 0.6}
"""The CBF filter's decay rate that a trial or run written before ``filter_gamma`` was
recorded flew, per dynamics profile where it is not today's default (``authors_code``
kept 0.3)."""


def intent_written_before(world: dict[str, Any]) -> bool:
    """The ``no_intent_broadcast`` of a trial spec or a run's ``off_nominal`` stored
    before the field existed: True where its command delay was compensated (the
    neighbours were predicted in straight flight), False where the intent plays no part."""
    return bool(world.get("command_delay_s")) and not world.get("no_delay_compensation")


def gamma_written_before(filter_name: str, dynamics: str) -> float | None:
    """The ``filter_gamma`` of a trial or run stored before the field existed: the decay
    rate its ``cbf`` filter flew (:data:`GAMMA_WRITTEN_BEFORE`); None (the default) for
    other filters and where the default has not changed."""
    return GAMMA_WRITTEN_BEFORE.get(dynamics) if filter_name == "cbf" else None


@dataclass(frozen=True)
class TrialSpec:
    """Everything that defines one trial (hashable, JSON-serialisable).

    ``traffic`` is the :class:`~layered_atm.config.TrafficConfig` mode; its default here,
    ``deterministic``, is what a trial file written before the field existed ran (``eval``
    plans ``stochastic`` trials unless told otherwise); ``flow`` the
    :class:`~layered_atm.flow.FlowConfig` mode (``fixed`` before it existed),
    ``merge_gap_km``, ``merge_spacing_km`` and ``merge_angle_free_deg`` its adaptive
    parameters (None: the defaults); ``metering_interval_s`` the demand at each entry point
    (``eval``: the paper's 15 s; ``capacity`` sweeps it)."""

    scenario: str
    agents: int
    trial: int
    seed: int
    controller: str = "rule"
    policy: str | None = None
    filter: str = "none"
    filter_walls: bool = False
    # the CBF filter's evasion rule and trigger (None: the dynamics profile's default)
    evasion: str | None = None
    evade_trigger: str | None = None
    # the CBF filter's decay rate (None: the dynamics profile's default for the run's
    # world, nominal or off-nominal, safety.CBFConfig)
    filter_gamma: float | None = None
    # the CBF filter's separation barrier (safety.barriers.BARRIERS)
    filter_barrier: str = BARRIER_WRITTEN_BEFORE
    dynamics: str = "paper"
    spawn: str = "metered"
    spawn_lookahead_s: float = SPAWN_LOOKAHEAD_S
    traffic: str = "deterministic"
    episode_s: float = 300.0
    num_slow: int = 0
    route_assignment: str = "round_robin"
    nmac_km: float = 0.1
    save_episode: bool = False
    flow: str = "fixed"
    metering_interval_s: float = 15.0
    # adaptive-flow parameters (experiments.eval_config.FLOW_PARAMETERS); None: the default
    merge_gap_km: float | None = None
    merge_spacing_km: float | None = None
    merge_angle_free_deg: float | None = None
    # the off-nominal world (experiments.eval_config.OFF_NOMINAL_FIELDS), nominal by default
    noise_m: float = 0.0
    nav_noise_m: float = 0.0
    dropout: float = 0.0
    sensing_delay_s: float = 0.0
    no_sensing_extrapolation: bool = False
    track_window_s: float = 5.0
    coast_s: float = 5.0
    command_delay_s: float = 0.0
    no_delay_compensation: bool = False
    no_intent_broadcast: bool = False
    wind_kt: float = 0.0
    wind_from_deg: float = 270.0
    wind_spread_kt: float = 0.0
    wind_from_spread_deg: float = 0.0
    gust_kt: float = 0.0
    noncoop: int = 0
    noncoop_mode: str = "route"
    noncoop_start_s: float = 0.0
    noncoop_declared: bool = False
    detect_window_s: float = 3.0
    fault: int = 0
    fault_turn_fraction: float = 0.5
    fault_accel_fraction: float = 0.5
    fault_brake_fraction: float = 0.5
    fault_v_max_kt: float = 120.0
    fault_undeclared: bool = False

    @property
    def key(self) -> str:
        return f"N{self.agents:03d}_t{self.trial:04d}"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def identity(self) -> dict[str, Any]:
        """Fields that change the trial's numbers (``save_episode`` does not)."""
        d = self.to_dict()
        d.pop("save_episode")
        return d


def trial_seed(base_seed: int, agents: int, trial: int) -> int:
    """Deterministic 32-bit seed of trial ``trial`` at ``agents`` aircraft.

    The whole base seed is used (any integer >= 0): its low 32 bits come first, its
    higher 32-bit words after ``(agents, trial)``, so seeds below 2**32 keep the values
    they always had and no two base seeds share a trial's episodes.
    """
    base = int(base_seed)
    if base < 0:
        raise ConfigError(f"--seed {base}: must be an integer >= 0")
    words = [base & 0xFFFFFFFF, int(agents), int(trial)]
    high = base >> 32
    while high:
        words.append(high & 0xFFFFFFFF)
        high >>= 32
    ss = np.random.SeedSequence(words)
    return int(ss.generate_state(1, dtype=np.uint32)[0])


# ---------------------------------------------------------------------------- helpers
def _umask_mode() -> int:
    """Permissions a plainly created file gets (0o666 minus the umask); ``mkstemp``
    creates its files 0o600, which would hide results from other users."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder + replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_savez(path: Path | str, **arrays: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez_compressed(tmp, **arrays)
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def json_safe(obj: Any) -> Any:
    """NaN/inf -> None, numpy scalars -> Python (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def limit_threads() -> None:
    """One torch thread per worker process: the pool already fills the cores. (Do not
    touch numba's thread count: that starts its OpenMP pool, whose spinning threads
    slow torch down ~80x; the simulator's kernels are single-threaded anyway.)"""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)


def resolve_controller(controller: str | None, policy: str | None) -> str:
    """Default controller: ``marl`` once the shipped checkpoint exists, else ``rule``."""
    if controller is not None:
        return controller
    if policy is not None:
        return "marl"
    return "marl" if DEFAULT_CHECKPOINT.is_file() else "rule"


SHIPPED_POLICIES = tuple(SHIPPED)


def default_policy_for(dynamics: str) -> str:
    """Shipped policy trained for a dynamics profile: ``authors_code`` for that profile
    when its checkpoint is installed, else ``default`` (trained under ``paper``)."""
    if dynamics == "authors_code" and (DEFAULT_CHECKPOINT.parent / "authors_code.pt").is_file():
        return "authors_code"
    return "default"


def check_policy(policy: str | None, dynamics: str | None = None) -> None:
    """Fail early (ConfigError) when the learned policy cannot be loaded; warn on stderr
    when it was trained under another dynamics profile than the one evaluated."""
    name = policy or "default"
    if name not in SHIPPED_POLICIES and not Path(name).is_file():
        raise ConfigError(
            f"--policy {policy!r}: file not found (shipped names: {', '.join(SHIPPED_POLICIES)})"
        )
    if name == "default" and not DEFAULT_CHECKPOINT.is_file():
        raise ConfigError(
            f"--controller marl: no shipped checkpoint at {DEFAULT_CHECKPOINT}; "
            "pass --policy PATH or use --controller rule"
        )
    trained = _load_policy(name).dynamics_profile
    if dynamics is not None and trained is not None and trained != dynamics:
        print(
            f"warning: policy {name!r} was trained under the {trained!r} dynamics profile "
            f"but is evaluated under {dynamics!r}",
            file=sys.stderr,
        )


# ---------------------------------------------------------------------------- one trial
_POLICIES: dict[str, Any] = {}
_NETWORKS: dict[str, Any] = {}
_FILTERS: dict[tuple, Any] = {}


def _load_policy(name: str) -> Any:
    if name not in _POLICIES:
        try:
            _POLICIES[name] = load_policy(name)
        except FileNotFoundError as exc:
            raise ConfigError(f"--policy {name!r}: {exc}") from None
    return _POLICIES[name]


def _network(scenario: str) -> Any:
    """The trial's network, loaded once per process; its warnings were reported when the
    run was planned (``network_warnings``), not again by each worker."""
    if scenario not in _NETWORKS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NetworkWarning)
            _NETWORKS[scenario] = load_network(scenario)
    return _NETWORKS[scenario]


def env_config(spec: TrialSpec) -> EnvConfig:
    """The episode settings of a trial (traffic magnitudes: the :class:`TrafficConfig`
    defaults; the off-nominal world: :func:`~experiments.eval_config.off_nominal_parts`)."""
    cfg = EnvConfig(
        **off_nominal_parts(spec),
        dynamics=DynamicsConfig.from_profile(spec.dynamics),
        episode_s=spec.episode_s,
        spawn=spec.spawn,
        spawn_lookahead_s=spec.spawn_lookahead_s,
        num_slow=spec.num_slow,
        route_assignment=spec.route_assignment,
        traffic=TrafficConfig(mode=spec.traffic),
        flow=flow_config(spec),
        metering_interval_s=spec.metering_interval_s,
    )
    cfg.validate()
    return cfg


def _policy(spec: TrialSpec, cfg: EnvConfig) -> Any:  # noqa: ANN401 - a Policy
    """The trial's flow-shaping policy; the learned one loaded once per process and
    flown by the compiled fast path (:class:`~controllers.fast_actor.FastPolicy`, whose
    commands do not depend on the batch)."""
    if spec.controller == "rule":
        return RuleBasedController(cfg.dynamics)
    name = spec.policy or "default"
    key = f"fast:{name}"
    if key not in _POLICIES:
        _POLICIES[key] = FastPolicy(_load_policy(name))
    return _POLICIES[key]


SENSING_ERROR_SIGMAS = 1.0


def declared_sensing_error_m(cfg: EnvConfig) -> float:
    """The bound on a neighbour's relative position error that trials declare to the CBF
    filter (``CBFConfig.sensing_error_m``): sqrt(e_sensing^2 + e_lead^2) m with

    * ``e_sensing`` = :data:`SENSING_ERROR_SIGMAS` x sqrt(sigma_noise^2 / m + sigma_bias^2
      + sigma_nav^2), ``m`` the tracker's receptions per track (one standard deviation of
      the relative error per axis: each step's error is independent, so a pair is rarely
      off by more for long; a larger factor buys separation with conformance);
    * ``e_lead`` = 1/2 sqrt((v_max omega_max)^2 + a^2) L^2, a = max(a_max, -a_min): how far
      a neighbour moved ahead in straight flight over the lead time ``L`` (the sensing
      delay its time stamps bridge plus the command delay the latency compensation
      bridges, s) can be from where its own unseen commands take it."""
    p, dyn = cfg.perception, cfg.dynamics
    m = p.track_steps(dyn.dt_s)
    sensing = SENSING_ERROR_SIGMAS * math.sqrt(
        p.position_noise_m**2 / m + p.position_bias_m**2 + p.nav_position_noise_m**2
    )
    return math.hypot(sensing, float(manoeuvre_error_m(dyn, declared_lead_time_s(cfg))))


def declared_lead_time_s(cfg: EnvConfig) -> float:
    """The lead time of delays that trials declare to the CBF filter
    (``CBFConfig.lead_time_s``, s): the sensing delay the time stamps bridge plus the
    command delay the latency compensation bridges with straight-flight predictions of
    the neighbours. With the intent broadcast the neighbours' states when the command acts
    are as well known as their sensed states now (:mod:`layered_atm.actuation`), so the
    command delay adds none."""
    p, act = cfg.perception, cfg.actuation
    bridged = act.delay_compensation and not act.intent_shared
    return (p.sensing_delay_s if p.extrapolate else 0.0) + (act.command_delay_s if bridged else 0.0)


def _filter(spec: TrialSpec, cfg: EnvConfig) -> CBFFilter | MVPFilter | None:
    """The trial's safety filter (built once per process and reused), or None."""
    if spec.filter == "none":
        return None
    key = (
        spec.filter,
        cfg.dynamics,
        cfg.separation_km,
        spec.filter_walls,
        spec.evasion,
        spec.evade_trigger,
        spec.filter_gamma,
        spec.filter_barrier,
        declared_sensing_error_m(cfg),
        declared_lead_time_s(cfg),
        cfg.off_nominal,
    )
    if key not in _FILTERS:
        if spec.filter == "mvp":
            _FILTERS[key] = MVPFilter(
                MVPConfig(dynamics=cfg.dynamics, separation_km=cfg.separation_km)
            )
        else:
            _FILTERS[key] = CBFFilter(
                CBFConfig(
                    dynamics=cfg.dynamics,
                    separation_km=cfg.separation_km,
                    corridor_walls=spec.filter_walls,
                    evasion=spec.evasion,
                    evade_trigger=spec.evade_trigger,
                    gamma=spec.filter_gamma,
                    barrier=spec.filter_barrier,
                    sensing_error_m=declared_sensing_error_m(cfg),
                    lead_time_s=declared_lead_time_s(cfg),
                    off_nominal=cfg.off_nominal,
                )
            )
    return _FILTERS[key]


def build_stack(spec: TrialSpec, cfg: EnvConfig) -> Stack:
    """The trial's policy and filter (loaded once per process and reused); the learned
    policy through the fast path (:class:`~controllers.fast_actor.FastPolicy`)."""
    return Stack(_policy(spec, cfg), _filter(spec, cfg))


# fields that lockstep trials may differ in: besides trial and seed, the per-trial number
# of slow aircraft (drawn when the episode is planned), its filter (called per step for
# the trials that have it), the NMAC distance (a metric) and whether to keep the record
_PER_TRIAL = (
    "trial",
    "seed",
    "num_slow",
    "filter",
    "filter_walls",
    "evasion",
    "evade_trigger",
    "filter_barrier",
    "nmac_km",
)


def group_key(spec: TrialSpec) -> tuple:
    """What trials must share to fly in lockstep: every field of the spec but
    ``trial``, ``seed``, ``num_slow``, ``filter``, ``filter_walls``, ``evasion``,
    ``evade_trigger``, ``filter_barrier``, ``nmac_km`` and
    ``save_episode`` (scenario, aircraft count, controller, dynamics, traffic, episode
    length, ...)."""
    d = spec.identity()
    for name in _PER_TRIAL:
        del d[name]
    return tuple(sorted(d.items()))


def run_group(
    specs: Sequence[TrialSpec], episode_dirs: str | None | Sequence[str | None] = None
) -> list[dict[str, Any]]:
    """Fly trials of one :func:`group_key` in lockstep; per spec, in order, ``{"spec",
    "row", "routes", "corridors", "wall_s"}`` (JSON-safe), as :func:`run_trial` gives.
    ``episode_dirs``: where each trial's episode file goes (one folder for all, or one
    per spec; used where ``save_episode``)."""
    t0 = time.perf_counter()
    first = specs[0]
    if any(group_key(s) != group_key(first) for s in specs):
        raise ConfigError("run_group: the trials differ in more than their per-trial fields")
    if episode_dirs is None or isinstance(episode_dirs, str):
        episode_dirs = [episode_dirs] * len(specs)
    net = _network(first.scenario)
    configs = [env_config(s) for s in specs]
    policy = _policy(first, configs[0])
    stacks = [Stack(policy, _filter(s, c)) for s, c in zip(specs, configs, strict=True)]
    seeds = [s.seed for s in specs]
    episodes = run_episodes(net, stacks, first.agents, configs, seeds=seeds)
    demand = plan_episodes(net, first.agents, configs, seeds).spawn_time  # as flown
    wall = (time.perf_counter() - t0) / len(specs)
    out = []
    for e, (spec, cfg, edir, (rec, flog)) in enumerate(
        zip(specs, configs, episode_dirs, episodes, strict=True)
    ):
        rec.demand_time_s = demand[e]
        row: dict[str, Any] = dict(episode_metrics(rec))
        row.update(flog.summary())
        row.update(
            flow_metrics(
                net,
                rec,
                goal_threshold_km=cfg.goal_threshold_km,
                spawn_speed_kt=cfg.spawn_speed_kt,
                a_max_mps2=cfg.dynamics.a_max_mps2,
                nmac_km=spec.nmac_km,
            )
        )
        row["episode_time_s"] = float(rec.num_steps * rec.dt_s)
        routes = route_statistics(net, rec)
        if spec.save_episode and edir is not None:
            save_episode(Path(edir) / f"{spec.key}.npz", rec, spec)
        out.append(
            json_safe(
                {
                    "spec": spec.to_dict(),
                    "row": row,
                    "routes": routes,
                    "corridors": corridor_conformance(net, rec),
                    "wall_s": wall,
                }
            )
        )
    return out


def run_trial(spec: TrialSpec, episode_dir: str | None = None) -> dict[str, Any]:
    """Fly one trial; return ``{"spec", "row", "routes", "corridors", "wall_s"}``
    (JSON-safe)."""
    return run_group([spec], episode_dir)[0]


def save_episode(path: Path, rec: Any, spec: TrialSpec) -> None:
    arrays = {
        f.name: getattr(rec, f.name)
        for f in dataclasses.fields(rec)
        if getattr(rec, f.name) is not None
    }
    arrays["spec_json"] = np.array(json.dumps(spec.to_dict()))
    atomic_savez(path, **arrays)


def load_episode(path: Path | str) -> tuple[Any, dict[str, Any]]:
    """``(EpisodeRecord, spec dict)`` from a file written by :func:`save_episode`.

    A file that cannot be read, is empty, truncated or corrupt, or lacks an array or has
    one of the wrong shape or type raises :class:`ConfigError` naming the file. The spec
    has every field (those added since the file was written take their defaults).
    """

    path = Path(path)

    def bad(why: str) -> ConfigError:
        return ConfigError(f"{path}: not a readable episode file ({why})")

    try:
        with path.open("rb") as fh:
            magic = fh.read(4)
        archive = magic in (b"PK\x03\x04", b"PK\x05\x06")  # a zip file, as npz are
        if archive:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
    except OSError as exc:
        raise bad(exc.strerror or type(exc).__name__) from None
    except (EOFError, ValueError, zipfile.BadZipFile, zlib.error) as exc:
        raise bad(f"truncated or corrupt: {exc}") from None
    if not archive:
        raise bad("empty file" if not magic else "not an .npz archive")
    if "spec_json" not in arrays:
        raise bad("no array 'spec_json'")
    try:
        spec = TrialStore.parse_spec(json.loads(str(arrays.pop("spec_json"))))
    except ValueError as exc:  # not JSON, or not a spec (ConfigError)
        raise bad(f"spec_json: {exc}") from None
    fields = {f.name: f for f in dataclasses.fields(EpisodeRecord)}
    missing = [n for n, f in fields.items() if n not in arrays and f.default is dataclasses.MISSING]
    if missing:
        raise bad("no array " + ", ".join(repr(n) for n in missing))
    kw = {k: v for k, v in arrays.items() if k in fields}
    shape = kw["pos"].shape
    if len(shape) != 3 or shape[2] != 2 or 0 in shape:
        raise bad(f"array 'pos' has shape {shape}, not (steps >= 1, aircraft >= 1, 2)")
    steps, each = shape[:2], shape[1:2]
    want = {  # array: (shape, dtype kinds)
        "dt_s": ((), "iuf"),
        "pos": ((*steps, 2), "iuf"),
        "spawn_pos": ((*each, 2), "iuf"),
        "speed": (steps, "iuf"),
        "min_dist_exact_m": (steps, "iuf"),
        "active": (steps, "b"),
        "inside": (steps, "b"),
        "los_sampled": (steps, "b"),
        "los_exact": (steps, "b"),
        "phase": (steps, "iu"),
        "leg": (steps, "iu"),
        "spawn_step": (each, "iu"),
        "finish_step": (each, "iu"),
        "route_id": (each, "iu"),
        "v_max_mps": (each, "iuf"),
        "route_length_m": (each, "iuf"),
        "free_flow_time_s": (each, "iuf"),
        "demand_time_s": (each, "iuf"),
    }
    kind_names = {"iuf": "numbers", "iu": "integers", "b": "booleans"}
    for k, (k_shape, kinds) in want.items():
        if k in kw and kw[k].shape != k_shape:
            raise bad(f"array {k!r} has shape {kw[k].shape}, not {k_shape}")
        if k in kw and kw[k].dtype.kind not in kinds:
            raise bad(f"array {k!r} holds {kw[k].dtype}, not {kind_names[kinds]}")
    kw["dt_s"] = float(kw["dt_s"])
    if not (math.isfinite(kw["dt_s"]) and kw["dt_s"] > 0):
        raise bad(f"dt_s {kw['dt_s']} is not > 0")
    return EpisodeRecord(**kw), spec.to_dict()


# ---------------------------------------------------------------------------- execution
def _exit_with_parent(parent: int) -> None:
    """End this worker when the evaluation that started it dies, even by SIGKILL.

    On Linux the kernel sends SIGKILL once the parent is gone (``PR_SET_PDEATHSIG``);
    elsewhere a daemon thread ends the process once it has been re-parented. Workers
    are therefore spawned by the evaluation itself, never by a forkserver: a forkserver
    lives as long as any of its workers, and its workers as long as it does.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        if libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0) == 0:
            if os.getppid() != parent:  # the parent died before the signal was armed
                os._exit(1)
            return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _worker_init(parent: int) -> None:
    """Pool worker set-up: one thread, Ctrl-C left to the parent (which stops the pool),
    and exit with the parent (process id ``parent``)."""

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent(parent)
    limit_threads()


Item = tuple[TrialSpec, str | None]  # a trial and the folder of its episode file


def lockstep_capacity(agents: int, episode_s: float) -> int:
    """Most trials of ``agents`` aircraft and ``episode_s`` s one lockstep chunk holds:
    :data:`LOCKSTEP_MAX_TRIALS`, fewer where they would exceed
    :data:`LOCKSTEP_MAX_AIRCRAFT_STEPS` (at the default 1 s step), at least one."""
    steps = agents * int(math.ceil(episode_s / DynamicsConfig().dt_s))
    return max(1, min(LOCKSTEP_MAX_TRIALS, LOCKSTEP_MAX_AIRCRAFT_STEPS // max(steps, 1)))


def lockstep_chunks(items: Sequence[Item], workers: int = 1) -> list[list[Item]]:
    """The items cut into chunks that fly in lockstep (module docstring): items of one
    :func:`group_key` (of any episode folders), in their order, at most
    :func:`lockstep_capacity` trials per chunk, each group cut evenly (sizes differing by
    one at most) into at least ``ceil(workers / groups)`` chunks where it has the trials;
    the largest chunks (aircraft x episode length x trials) first, which keeps a pool busy
    until the end."""
    groups: dict[tuple, list[Item]] = {}
    for it in items:
        groups.setdefault(group_key(it[0]), []).append(it)
    least = -(-max(workers, 1) // max(len(groups), 1))
    chunks: list[list[Item]] = []
    for group in groups.values():
        cap = lockstep_capacity(group[0][0].agents, group[0][0].episode_s)
        k = min(len(group), max(-(-len(group) // cap), least))
        bounds = np.cumsum([0] + [len(group) // k + (i < len(group) % k) for i in range(k)])
        chunks += [group[lo:hi] for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]
    return sorted(
        chunks,
        key=lambda c: (-c[0][0].agents * c[0][0].episode_s * len(c), c[0][0].trial, str(c[0][1])),
    )


def _run_chunk(chunk: Sequence[Item]) -> list[dict[str, Any]]:
    """Fly one chunk of :func:`lockstep_chunks`; the results in the chunk's order."""
    return run_group([s for s, _ in chunk], [d for _, d in chunk])


def run_trials(
    specs: Sequence[TrialSpec],
    *,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    episode_dir: str | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run ``specs`` in lockstep chunks (:func:`lockstep_chunks`) and return their results
    in the order of ``specs``.

    ``on_result`` is called in the parent process as each trial finishes (any order; the
    trials of a chunk one after the other once the chunk is done).
    """
    specs = list(specs)
    results: dict[str, dict[str, Any]] = {}
    bar = progress_bar(len(specs), progress)

    def done(res: dict[str, Any]) -> None:
        results[TrialSpec(**res["spec"]).key] = res
        if on_result is not None:
            on_result(res)
        bar.update(1)

    items = [(s, episode_dir) for s in specs]
    try:
        if specs and backend == "ray":
            _run_ray(lockstep_chunks(items, workers), address, done, workers)
        elif specs:
            run_pool(items, workers, lambda r, _d: done(r))
    finally:
        bar.close()
    return [results[s.key] for s in specs]


def run_pool(
    items: Sequence[Item], workers: int, done: Callable[[dict[str, Any], str | None], None]
) -> None:
    """Run ``(spec, episode folder)`` items in lockstep chunks (:func:`lockstep_chunks`)
    on a local process pool of ``workers`` (in this process for one worker or one
    chunk); ``done(result, episode folder)`` is called in this process for each trial as
    its chunk finishes.

    Workers are fresh interpreters (spawn: numba's threading layer does not survive
    fork), ignore Ctrl-C (this process stops them) and exit when this process dies.
    """
    chunks = lockstep_chunks(items, workers)
    if workers <= 1 or len(chunks) <= 1:
        for chunk in chunks:
            for res, (_, folder) in zip(_run_chunk(chunk), chunk, strict=True):
                done(res, folder)
        return
    ctx = mp.get_context("spawn")
    ex = ProcessPoolExecutor(
        max_workers=min(workers, len(chunks)),
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(os.getpid(),),
    )
    try:
        futs = {ex.submit(_run_chunk, c): c for c in chunks}
        for f in as_completed(futs):
            for res, (_, folder) in zip(f.result(), futs[f], strict=True):
                done(res, folder)
    except BaseException:
        # Ctrl-C or a failed trial: do not wait for the trials still running
        procs = list((getattr(ex, "_processes", None) or {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(timeout=5)
        raise
    ex.shutdown(wait=True)


def _run_ray(
    chunks: Sequence[Sequence[Item]],
    address: str | None,
    done: Callable[[dict[str, Any]], None],
    workers: int,
) -> None:
    try:
        import ray
    except ModuleNotFoundError:
        raise ConfigError(
            "--backend ray needs Ray: pip install 'layered-atm[ray]' (or pip install ray)"
        ) from None
    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"address": address} if address else {"num_cpus": max(workers, 1)}
        root = str(Path(__file__).resolve().parent.parent)
        kw["runtime_env"] = {
            "env_vars": {"PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
        }
        ray.init(ignore_reinit_error=True, log_to_driver=False, include_dashboard=False, **kw)
        started = True

    @ray.remote(num_cpus=1)
    def remote_chunk(
        spec_dicts: list[dict[str, Any]], edirs: list[str | None]
    ) -> list[dict[str, Any]]:
        limit_threads()
        return run_group([TrialSpec(**d) for d in spec_dicts], edirs)

    try:
        pending = [
            remote_chunk.remote([s.to_dict() for s, _ in c], [d for _, d in c]) for c in chunks
        ]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                for res in ray.get(r):
                    done(res)
    finally:
        if started:
            ray.shutdown()


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, enabled: bool) -> Any:  # noqa: ANN401 - tqdm or _NoBar
    """A progress bar over ``total`` trials (tqdm), or one that shows nothing."""
    if not enabled or total == 0:
        return _NoBar()
    return tqdm(total=total, unit="trial", desc="trials", dynamic_ncols=True)


# ---------------------------------------------------------------------------- resume store
# a metric every trial row has had since the metric definitions of layered_atm.metrics
# (traversal speed and I%, shortest path, throughput bound) and the travel time from the
# demand time (entry delay); rows without it are rerun
CURRENT_METRICS_KEY = "entry_delay_mean_s"


class TrialStore:
    """One JSON file per finished trial under ``root/trials``; resume-aware.

    A trial file that is not a valid result (unreadable, not JSON, or lacking or
    mistyping a part of one) counts as not done: a warning names it, and the trial runs
    again and overwrites it.
    """

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.dir = self.root / "trials"

    def path(self, spec: TrialSpec) -> Path:
        return self.dir / f"{spec.key}.json"

    @staticmethod
    def parse_spec(d: Any) -> TrialSpec:
        """The :class:`TrialSpec` of a spec dict as trial and episode files store it
        (fields added since it was written take their defaults, but the evasion rule and
        trigger, the spawn look-ahead, the CBF decay rate and the intent broadcast the
        values such a trial flew: ``bearing``, ``condition``, 0 s,
        :func:`gamma_written_before`, none with a compensated command delay); ConfigError
        naming the first unknown, missing or mistyped field."""

        if not isinstance(d, dict):
            raise ConfigError("the spec is not an object")
        if "no_intent_broadcast" not in d:
            d = {**d, "no_intent_broadcast": intent_written_before(d)}
        if "filter_gamma" not in d:
            d = {
                **d,
                "filter_gamma": gamma_written_before(
                    d.get("filter", "none"), d.get("dynamics", "paper")
                ),
            }
        d = {**WRITTEN_BEFORE, **d}
        hints = typing.get_type_hints(TrialSpec)
        required = [
            f.name for f in dataclasses.fields(TrialSpec) if f.default is dataclasses.MISSING
        ]
        unknown = sorted(set(d) - set(hints))
        if unknown:
            raise ConfigError(f"unknown spec field {unknown[0]!r}")
        for name in required:
            if name not in d:
                raise ConfigError(f"spec lacks {name!r}")
        for name, v in d.items():
            hint = hints[name]
            ok = isinstance(v, (int, float) if hint is float else hint)
            if not ok or (isinstance(v, bool) and hint is not bool):
                raise ConfigError(f"spec field {name!r} must be {getattr(hint, '__name__', hint)}")
        return TrialSpec(**d)

    @classmethod
    def read(cls, path: Path) -> tuple[dict[str, Any], TrialSpec]:
        """``(result, its spec)`` from a trial file; ConfigError naming the file when it is
        not a valid result. The result's spec has every field."""

        def bad(why: str) -> ConfigError:
            return ConfigError(f"{path}: not a valid trial result ({why})")

        try:
            res = json.loads(path.read_text())
        except OSError as exc:
            raise bad(exc.strerror or type(exc).__name__) from None
        except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
            raise bad(f"not JSON: {exc}") from None
        if not isinstance(res, dict):
            raise bad("not a JSON object")
        for key in ("spec", "row", "routes", "wall_s"):
            if key not in res:
                raise bad(f"no {key!r}")
        try:
            spec = cls.parse_spec(res["spec"])
        except ConfigError as exc:
            raise bad(str(exc)) from None
        number = (int, float)
        row, wall = res["row"], res["wall_s"]
        if not (
            isinstance(row, dict) and all(v is None or isinstance(v, number) for v in row.values())
        ):
            raise bad("'row' must map metric names to numbers")
        for key in ("routes", "corridors"):  # corridors: absent in files of older versions
            if not (
                isinstance(res.get(key, []), list)
                and all(isinstance(x, dict) for x in res.get(key, []))
            ):
                raise bad(f"{key!r} must be a list of objects")
        if isinstance(wall, bool) or not isinstance(wall, number):
            raise bad("'wall_s' must be a number")
        res["spec"] = spec.to_dict()
        return res, spec

    def load(self, spec: TrialSpec) -> dict[str, Any] | None:
        """The stored result of ``spec``, or None: not run yet, run with another spec, or
        a file that is not a valid result (see the class)."""
        p = self.path(spec)
        if not p.is_file():
            return None
        try:
            res, stored = self.read(p)
        except ConfigError as exc:
            print(f"warning: {exc}; running the trial again", file=sys.stderr)
            return None
        if stored.identity() != spec.identity():
            return None
        if CURRENT_METRICS_KEY not in res["row"]:
            print(
                f"warning: {p}: its metrics follow earlier definitions; running the trial again",
                file=sys.stderr,
            )
            return None
        return res

    def save(self, res: dict[str, Any]) -> None:
        spec = TrialSpec(**res["spec"])
        atomic_write_text(self.path(spec), json.dumps(res, sort_keys=True))

    def split(self, specs: Iterable[TrialSpec]) -> tuple[list[dict[str, Any]], list[TrialSpec]]:
        """``(finished results, specs still to run)``."""
        have, todo = [], []
        for s in specs:
            r = self.load(s)
            if r is None:
                todo.append(s)
            else:
                have.append(r)
        return have, todo
