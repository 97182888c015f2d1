"""PettingZoo ``ParallelEnv`` over one episode of the batched simulator.

``CorridorEnv(network, num_agents=..., seed=...)``: agents are ``"aircraft_<i>"``; an
agent is present (in ``env.agents``) from its entry into the airspace until it reaches
its goal (terminated) or the episode runs out (truncated). Observations are dicts
``{"vector": (20,), "neighbors": (K, 5), "neighbor_mask": (K,)}`` (see
:mod:`layered_atm.observations`); actions are ``[turn rate rad/s, acceleration m/s^2]``
within the dynamics profile's limits. Each step's ``info`` carries every reward term
under ``reward/<term>`` and the separation flags.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from layered_atm.config import EnvConfig
from layered_atm.network import Network, load_network
from layered_atm.observations import NEIGHBOR_DIM, OBS_DIM, Observation
from layered_atm.render import render_frame
from layered_atm.sim import BatchedCorridorSim
from layered_atm.validation import ConfigError, require_choice


class CorridorEnv(ParallelEnv):
    """Multi-aircraft corridor-network environment (PettingZoo parallel API)."""

    metadata = {"name": "layered_atm_corridor_v0", "render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        network: Network | str = "single",
        num_agents: int = 5,
        seed: int | None = None,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            require_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.network = load_network(network) if isinstance(network, str) else network
        self.config = config or EnvConfig()
        self.render_mode = render_mode
        self._seed = seed
        self.sim = BatchedCorridorSim(
            self.network, num_agents, 1, config=self.config, seed=seed, autoreset=False
        )
        self.possible_agents = [f"aircraft_{i}" for i in range(num_agents)]
        self.agents: list[str] = []
        self._obs: Observation | None = None
        dyn = self.config.dynamics
        self._action_space = gymnasium.spaces.Box(
            low=np.array([-dyn.omega_max_radps, dyn.a_min_mps2], dtype=np.float32),
            high=np.array([dyn.omega_max_radps, dyn.a_max_mps2], dtype=np.float32),
            dtype=np.float32,
        )
        k = self.config.max_neighbors
        self._observation_space = gymnasium.spaces.Dict(
            {
                "vector": gymnasium.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
                "neighbors": gymnasium.spaces.Box(-np.inf, np.inf, (k, NEIGHBOR_DIM), np.float32),
                "neighbor_mask": gymnasium.spaces.MultiBinary(k),
            }
        )

    @functools.cache  # noqa: B019 - one space object per agent, as the API asks
    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        return self._observation_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._action_space

    def _agent_obs(self, i: int) -> dict[str, np.ndarray]:
        o = self._obs
        return {
            "vector": o.vector[0, i].copy(),
            "neighbors": o.neighbors[0, i].copy(),
            "neighbor_mask": o.neighbor_mask[0, i].astype(np.int8),
        }

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict], dict[str, dict]]:
        route_ids = (options or {}).get("route_ids")
        if seed is None and self._seed is not None and self._obs is None:
            seed = self._seed
        self._obs = self.sim.reset(seed, route_ids=route_ids)
        self.agents = [a for i, a in enumerate(self.possible_agents) if self.sim.active[0, i]]
        obs = {a: self._agent_obs(self.possible_agents.index(a)) for a in self.agents}
        return obs, {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        if self._obs is None:
            raise ConfigError("call reset() before step()")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ConfigError(f"actions given for agents not in the episode: {sorted(unknown)}")
        a = np.zeros((1, len(self.possible_agents), 2))
        for name, act in actions.items():
            arr = np.asarray(act, dtype=np.float64)
            if arr.shape != (2,):
                raise ConfigError(
                    f"action of {name} has shape {arr.shape}; expected (2,) = (omega, a)"
                )
            a[0, self.possible_agents.index(name)] = arr
        res = self.sim.step(a)
        self._obs = res.obs
        was = res.info["active"][0]
        now = self.sim.active[0]
        truncate = bool(res.episode_end[0])
        present = was | now
        obs, rew, term, trunc, infos = {}, {}, {}, {}, {}
        for i, name in enumerate(self.possible_agents):
            if not present[i]:
                continue
            obs[name] = self._agent_obs(i)
            rew[name] = float(res.reward[0, i])
            term[name] = bool(res.done[0, i])
            trunc[name] = truncate and not term[name]
            infos[name] = {f"reward/{k}": float(v[0, i]) for k, v in res.reward_terms.items()}
            infos[name]["los_sampled"] = bool(res.info["los_sampled"][0, i])
            infos[name]["los_exact"] = bool(res.info["los_exact"][0, i])
        self.agents = [] if truncate else [a for i, a in enumerate(self.possible_agents) if now[i]]
        return obs, rew, term, trunc, infos

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_frame(self.network, self.sim, env_index=0)

    def close(self) -> None:
        pass
