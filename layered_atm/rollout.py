"""Run evaluation episodes with a :class:`~layered_atm.Stack` and record every step.

:func:`run_episodes` flies several episodes of one network and aircraft count in
lockstep: one :class:`BatchedCorridorSim` with the episodes on its episode axis (no
autoreset), one policy call per step for all episodes still running and one call of each
safety filter for the running episodes that have it (episodes may differ in their filter
and their number of slow aircraft). Episode ``e`` is planned from its own seed and config
(:func:`~layered_atm.traffic.plan_episodes`) and the simulator, the policy and the filters
compute each episode from its own data only, so its record is the one :func:`run_episode`
gives for that seed alone, bit for bit, whichever episodes fly beside it. An episode that
ends (all aircraft done, or ``episode_s``) is frozen by the simulator and left out of the
policy and filter calls from then on; its record stops at its last step.

A learned (torch) policy needs :class:`RowPaddedPolicy` around it for that: torch's
elementwise CPU kernels compute the last elements of a tensor that do not fill a whole
SIMD block with scalar code, whose results can differ from the vector code's in the last
bit (``softplus`` does), so an aircraft's command would otherwise depend on how many
rows are computed with it. Numpy policies (the rule-based controller) need nothing.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from layered_atm.config import EnvConfig
from layered_atm.metrics import EpisodeRecord
from layered_atm.network import Network
from layered_atm.observations import Observation
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import Stack
from layered_atm.traffic import plan_episodes
from layered_atm.units import KM_TO_M
from layered_atm.validation import ConfigError

# per-step arrays of the simulator's info kept in the record, each (E, N) per step
_RECORDED = ("active", "phase", "inside", "leg", "los_sampled", "los_exact")


@dataclass
class FilterLog:
    """Safety-filter activity over an episode, counted over active aircraft-steps."""

    aircraft_steps: int = 0
    intervened: int = 0
    intervened_any: int = 0
    infeasible: int = 0
    delta_omega_sum: float = 0.0
    delta_a_sum: float = 0.0

    def summary(self) -> dict[str, float]:
        n = max(self.aircraft_steps, 1)
        return {
            "filter_intervention_pct": 100.0 * self.intervened / n,
            "filter_intervention_any_pct": 100.0 * self.intervened_any / n,
            "filter_infeasible_count": float(self.infeasible),
            "filter_infeasible_pct": 100.0 * self.infeasible / n,
            "filter_mean_abs_delta_omega_radps": self.delta_omega_sum / n,
            "filter_mean_abs_delta_a_mps2": self.delta_a_sum / n,
        }


class _FilterCounts:
    """:class:`FilterLog` counters of ``E`` episodes, accumulated step by step."""

    def __init__(self, num_envs: int) -> None:
        self.aircraft_steps = np.zeros(num_envs, dtype=np.int64)
        self.intervened = np.zeros(num_envs, dtype=np.int64)
        self.intervened_any = np.zeros(num_envs, dtype=np.int64)
        self.infeasible = np.zeros(num_envs, dtype=np.int64)
        self.delta_omega = np.zeros(num_envs)
        self.delta_a = np.zeros(num_envs)

    def add(self, envs: np.ndarray, info: dict[str, np.ndarray] | None, active: np.ndarray) -> None:
        """Count one step of the episodes ``envs (E',)`` from the filter's ``info``
        (``(E', N)`` arrays) and the aircraft ``active (E', N)`` during the step."""
        if info is None:
            return
        self.aircraft_steps[envs] += active.sum(-1)
        self.intervened[envs] += (np.asarray(info["intervened"]) & active).sum(-1)
        any_change = np.asarray(info.get("intervened_any", info["intervened"]))
        self.intervened_any[envs] += (any_change & active).sum(-1)
        self.infeasible[envs] += (np.asarray(info["infeasible"]) & active).sum(-1)
        self.delta_omega[envs] += np.abs(np.where(active, info["delta_omega"], 0.0)).sum(-1)
        self.delta_a[envs] += np.abs(np.where(active, info["delta_a"], 0.0)).sum(-1)

    def log(self, e: int) -> FilterLog:
        return FilterLog(
            aircraft_steps=int(self.aircraft_steps[e]),
            intervened=int(self.intervened[e]),
            intervened_any=int(self.intervened_any[e]),
            infeasible=int(self.infeasible[e]),
            delta_omega_sum=float(self.delta_omega[e]),
            delta_a_sum=float(self.delta_a[e]),
        )


class RowPaddedPolicy:
    """``policy`` run on every aircraft of a batch as the rows of one padded episode.

    :meth:`act` flattens the ``E x N`` aircraft of the observation into one episode of
    ``E N`` rows, appends inactive all-zero rows up to a multiple of :attr:`ROWS`, and
    returns the policy's commands of the real rows, shaped ``(E, N, 2)``. For a
    per-aircraft (decentralized) policy the commands are those of ``policy`` itself up
    to the last bit; every row then lies in whole SIMD blocks of torch's elementwise
    kernels (module docstring), so a row's command does not depend on the batch.
    """

    ROWS = 64  # rows per block: tensors (B, k) then fill whole 32-float blocks

    def __init__(self, policy: Any) -> None:  # noqa: ANN401 - any Policy
        self.policy = policy

    def act(self, obs: Observation) -> np.ndarray:
        """Commands ``(E, N, 2)``: turn rate (rad/s), acceleration (m/s^2)."""
        E, N = obs.active.shape
        rows = -(-E * N // self.ROWS) * self.ROWS
        padded: dict[str, Any] = {"sensed": None}  # a learned policy reads its own rows only
        for f in dataclasses.fields(obs):
            if f.name == "sensed":
                continue
            v = np.asarray(getattr(obs, f.name))
            flat = np.zeros((1, rows, *v.shape[2:]), dtype=v.dtype)
            flat[0, : E * N] = v.reshape(E * N, *v.shape[2:])
            padded[f.name] = flat
        cmd = np.asarray(self.policy.act(Observation(**padded)))
        return cmd[0, : E * N].reshape(E, N, 2)


def _episodes_of(obs: Observation, envs: np.ndarray) -> Observation:
    """The observation of the episodes ``envs`` only."""
    parts = {f.name: getattr(obs, f.name) for f in dataclasses.fields(obs)}
    sensed = parts.pop("sensed")
    return Observation(
        **{k: v[envs] for k, v in parts.items()},
        sensed=None if sensed is None else sensed.select(envs),
    )


def _per_episode(value: Any, count: int, name: str) -> list[Any]:  # noqa: ANN401
    """``value`` once per episode: a sequence of ``count`` items, or one item for all."""
    if isinstance(value, Sequence):
        if len(value) != count:
            raise ConfigError(f"{name}: {len(value)} given for {count} episodes")
        return list(value)
    return [value] * count


@dataclass(frozen=True)
class StepView:
    """What a :func:`run_episodes` callback sees of one step, before the simulator moves.

    ``step``: the step's index (from 0); ``episodes (E',)``: the indices (into ``seeds``) of
    the episodes still running, the rows of every array here; ``state (E', N, 4)``: the
    true state (m, rad, m/s); ``obs``: the observation the commands were taken from
    (perceived, in an off-nominal world); ``nominal`` and ``command (E', N, 2)``: the
    policy's and the certified (filtered) commands (rad/s, m/s^2); ``filter_info``: the
    filters' per-aircraft record ``(E', N)`` arrays (keys all the episodes' filters give;
    episodes without a filter read as unmodified), None when no episode has a filter."""

    step: int
    episodes: np.ndarray
    state: np.ndarray
    obs: Observation
    nominal: np.ndarray
    command: np.ndarray
    filter_info: dict[str, np.ndarray] | None


def run_episodes(
    network: Network,
    stacks: Stack | Sequence[Stack],
    num_agents: int,
    configs: EnvConfig | Sequence[EnvConfig] | None = None,
    seeds: Sequence[int] = (0,),
    route_ids: np.ndarray | None = None,
    callback: Callable[[StepView], None] | None = None,
) -> list[tuple[EpisodeRecord, FilterLog]]:
    """Fly one episode per seed in lockstep (module docstring); per seed, in order, the
    episode's per-step record and filter log.

    ``stacks`` and ``configs``: one per episode, or one for all. The stacks share one
    proposal (the same policy and per-aircraft policies), computed once per step for all
    running episodes; each distinct certification (filter and per-aircraft filters) runs
    once per step for the running episodes that have it. The configs may differ only in
    ``num_slow``, which is drawn when an episode is planned. ``callback(view)``, if
    given, is called every step with a :class:`StepView`.
    """
    E, N = len(seeds), num_agents
    stacks = _per_episode(stacks, E, "stacks")
    configs = _per_episode(configs or EnvConfig(), E, "configs")
    proposer = stacks[0]
    if any(st.proposal_key() != proposer.proposal_key() for st in stacks):
        raise ConfigError("run_episodes: the stacks must share one policy")
    cfg = configs[0]
    if any(dataclasses.replace(c, num_slow=cfg.num_slow) != cfg for c in configs):
        raise ConfigError("run_episodes: the configs may differ in num_slow only")
    certifiers: dict[tuple, Stack] = {}
    for st in stacks:
        if st.filtered:
            certifiers.setdefault(st.certify_key(), st)
    keys = list(certifiers)
    certifier_of = np.array([keys.index(st.certify_key()) if st.filtered else -1 for st in stacks])
    sim = BatchedCorridorSim(network, N, E, config=cfg, seed=seeds[0], autoreset=False)
    obs = sim.reset(route_ids=route_ids, plan=plan_episodes(network, N, configs, seeds, route_ids))
    spawn_pos = sim.spawn_state[..., :2].copy()
    steps: dict[str, list[np.ndarray]] = {k: [] for k in (*_RECORDED, "pos", "speed", "mind")}
    end_step = np.full(E, -1, dtype=np.int64)
    counts = _FilterCounts(E)
    for t in range(cfg.num_steps):
        running = np.flatnonzero(end_step < 0)
        sub = obs if running.size == E else _episodes_of(obs, running)
        nominal = proposer.propose(sub)
        cmd_sub = nominal
        filtered = []
        for k, stack in enumerate(certifiers.values()):
            mine = np.flatnonzero(certifier_of[running] == k)
            if mine.size == running.size:
                cmd_sub, info = stack.certify(sub, nominal)
            elif mine.size:
                safe, info = stack.certify(_episodes_of(sub, mine), nominal[mine])
                cmd_sub = cmd_sub.copy() if cmd_sub is nominal else cmd_sub
                cmd_sub[mine] = safe
            else:
                continue
            filtered.append((mine, info))
        if callback is not None:
            callback(
                StepView(
                    step=t,
                    episodes=running,
                    state=sim.state[running].copy(),
                    obs=sub,
                    nominal=nominal,
                    command=cmd_sub,
                    filter_info=_joined_info(filtered, nominal),
                )
            )
        cmd = cmd_sub
        if running.size < E:
            cmd = np.zeros((E, N, 2))
            cmd[running] = cmd_sub
        res = sim.step(cmd)
        info = res.info
        for mine, finfo in filtered:
            envs = running[mine]
            counts.add(envs, finfo, info["active"][envs])
        for k in _RECORDED:
            steps[k].append(np.asarray(info[k]))
        steps["pos"].append(sim.state[..., :2].copy())
        steps["speed"].append(sim.state[..., 3].copy())
        steps["mind"].append(info["min_dist_exact_m"])
        obs = res.obs
        end_step[res.episode_end] = t + 1
        if (end_step >= 0).all():
            break
    end_step[end_step < 0] = len(steps["pos"])
    arrays = {k: np.stack(v, axis=1) for k, v in steps.items()}  # (E, T, ...)
    routes = network.routes
    noncoop = sim.noncoop if sim.world else np.zeros((E, N), dtype=bool)
    out = []
    for e in range(E):
        T = int(end_step[e])
        rec = {k: np.ascontiguousarray(v[e, :T]) for k, v in arrays.items()}
        rlen = np.array([network.route_length_km(routes[r]) for r in sim.route_id[e]]) * KM_TO_M
        out.append(
            (
                EpisodeRecord(
                    dt_s=cfg.dynamics.dt_s,
                    pos=rec["pos"],
                    speed=rec["speed"],
                    active=rec["active"],
                    phase=rec["phase"],
                    inside=rec["inside"],
                    leg=rec["leg"],
                    los_sampled=rec["los_sampled"],
                    los_exact=rec["los_exact"],
                    min_dist_exact_m=rec["mind"],
                    spawn_step=sim.spawn_step[e].copy(),
                    finish_step=sim.finish_step[e].copy(),
                    route_id=sim.route_id[e].copy(),
                    v_max_mps=sim.v_max[e].copy(),
                    route_length_m=rlen if not network.randomized else np.full(N, np.nan),
                    spawn_pos=spawn_pos[e],
                    noncooperative=noncoop[e].copy(),
                ),
                counts.log(e),
            )
        )
    return out


def _joined_info(
    filtered: list[tuple[np.ndarray, dict[str, np.ndarray]]], nominal: np.ndarray
) -> dict[str, np.ndarray] | None:
    """The filter infos of groups of episodes (rows ``mine`` of ``nominal``) as one record
    over all rows (the keys every group has); rows without a filter read as unmodified."""
    if not filtered:
        return None
    keys = set.intersection(*(set(info) for _, info in filtered))
    out: dict[str, np.ndarray] = {}
    for k in keys:
        first = np.asarray(filtered[0][1][k])
        full = np.zeros((nominal.shape[0],) + first.shape[1:], dtype=first.dtype)
        if k in ("nominal", "certified"):
            full[:] = nominal
        for mine, info in filtered:
            full[mine] = info[k]
        out[k] = full
    return out


def run_episode(
    network: Network,
    stack: Stack,
    num_agents: int,
    config: EnvConfig | None = None,
    seed: int = 0,
    route_ids: np.ndarray | None = None,
    callback: Callable[[StepView], None] | None = None,
) -> tuple[EpisodeRecord, FilterLog]:
    """Fly one episode (no autoreset) and return its per-step record and filter log;
    ``callback``: as in :func:`run_episodes`."""
    return run_episodes(network, stack, num_agents, config, [seed], route_ids, callback)[0]
