"""Run one evaluation episode with a :class:`~layered_atm.Stack` and record every step."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from layered_atm.config import EnvConfig
from layered_atm.metrics import EpisodeRecord
from layered_atm.network import Network
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import Stack
from layered_atm.units import KM_TO_M


@dataclass
class FilterLog:
    """Safety-filter activity over an episode, counted over active aircraft-steps."""

    aircraft_steps: int = 0
    intervened: int = 0
    infeasible: int = 0
    delta_omega_sum: float = 0.0
    delta_a_sum: float = 0.0
    extras: dict[str, Any] = field(default_factory=dict)

    def add(self, info: dict[str, np.ndarray] | None, active: np.ndarray) -> None:
        if info is None:
            return
        self.aircraft_steps += int(active.sum())
        self.intervened += int((np.asarray(info["intervened"]) & active).sum())
        self.infeasible += int((np.asarray(info["infeasible"]) & active).sum())
        self.delta_omega_sum += float(np.abs(np.where(active, info["delta_omega"], 0.0)).sum())
        self.delta_a_sum += float(np.abs(np.where(active, info["delta_a"], 0.0)).sum())

    def summary(self) -> dict[str, float]:
        n = max(self.aircraft_steps, 1)
        return {
            "filter_intervention_pct": 100.0 * self.intervened / n,
            "filter_infeasible_count": float(self.infeasible),
            "filter_infeasible_pct": 100.0 * self.infeasible / n,
            "filter_mean_abs_delta_omega_radps": self.delta_omega_sum / n,
            "filter_mean_abs_delta_a_mps2": self.delta_a_sum / n,
        }


def run_episode(
    network: Network,
    stack: Stack,
    num_agents: int,
    config: EnvConfig | None = None,
    seed: int = 0,
    route_ids: np.ndarray | None = None,
) -> tuple[EpisodeRecord, FilterLog]:
    """Fly one episode (no autoreset) and return its per-step record and filter log."""
    cfg = config or EnvConfig()
    sim = BatchedCorridorSim(network, num_agents, 1, config=cfg, seed=seed, autoreset=False)
    obs = sim.reset(seed, route_ids=route_ids)
    spawn_pos = sim.spawn_state[0, :, :2].copy()
    T, N = cfg.num_steps, num_agents
    keys = ("active", "phase", "inside", "leg", "los_sampled", "los_exact")
    buf: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    pos, speed, mind = [], [], []
    flog = FilterLog()
    for _ in range(T):
        cmd = stack.act(obs)
        res = sim.step(cmd)
        info = res.info
        flog.add(
            stack.last_filter_info
            and {
                k: np.asarray(v)[0]
                for k, v in stack.last_filter_info.items()
                if k in ("intervened", "infeasible", "delta_omega", "delta_a")
            },
            info["active"][0],
        )
        for k in keys:
            buf[k].append(np.asarray(info[k][0]))
        pos.append(sim.state[0, :, :2].copy())
        speed.append(sim.state[0, :, 3].copy())
        mind.append(info["min_dist_exact_m"][0])
        obs = res.obs
        if res.episode_end[0]:
            break
    routes = network.routes
    rlen = np.array([network.route_length_km(routes[r]) for r in sim.route_id[0]]) * KM_TO_M
    rec = EpisodeRecord(
        dt_s=cfg.dynamics.dt_s,
        pos=np.array(pos),
        speed=np.array(speed),
        active=np.array(buf["active"]),
        phase=np.array(buf["phase"]),
        inside=np.array(buf["inside"]),
        leg=np.array(buf["leg"]),
        los_sampled=np.array(buf["los_sampled"]),
        los_exact=np.array(buf["los_exact"]),
        min_dist_exact_m=np.array(mind),
        spawn_step=sim.spawn_step[0].copy(),
        finish_step=sim.finish_step[0].copy(),
        route_id=sim.route_id[0].copy(),
        v_max_mps=sim.v_max[0].copy(),
        route_length_m=rlen if not network.randomized else np.full(N, np.nan),
        spawn_pos=spawn_pos,
    )
    return rec, flog
