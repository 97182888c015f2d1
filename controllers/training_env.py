"""The training environment: dense and plain single-corridor episodes stepped together.

:class:`MixedSim` holds two :class:`~layered_atm.sim.BatchedCorridorSim`: the first
``TrainConfig.num_dense_envs`` episodes under ``env`` (its dense randomization), the
rest under ``plain_env`` (``plain_single``), seeded ``seed`` and ``seed + 7919``, both
with the run's reward config and curriculum. They step in lockstep and their arrays are
concatenated along the episode axis; each episode auto-resets on its own.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers.train_config import TrainConfig
from layered_atm.network import load_network
from layered_atm.observations import Observation
from layered_atm.rewards import TERMS, RewardWeights
from layered_atm.sim import BatchedCorridorSim
from layered_atm.validation import ConfigError

PLAIN_SEED_OFFSET = 7919  # the plain episodes' generator is not the dense one's


class MixedSim:
    """``num_dense_envs`` episodes of the dense randomization and the rest of the
    paper's plain ranges (module docstring)."""

    def __init__(self, cfg: TrainConfig) -> None:
        net = load_network(cfg.network)
        kw = dict(
            reward_config=cfg.reward, curriculum=cfg.curriculum, final_obs=cfg.bootstrap_time_limit
        )
        self.bootstrap = cfg.bootstrap_time_limit
        nd = cfg.num_dense_envs
        self.sims = []
        if nd:
            self.sims.append(
                BatchedCorridorSim(net, cfg.num_agents, nd, config=cfg.env, seed=cfg.seed, **kw)
            )
        if cfg.num_envs - nd:
            self.sims.append(
                BatchedCorridorSim(
                    net,
                    cfg.num_agents,
                    cfg.num_envs - nd,
                    config=cfg.plain_env,
                    seed=cfg.seed + PLAIN_SEED_OFFSET,
                    **kw,
                )
            )
        self.observations = [
            s.reset(s_seed)
            for s, s_seed in zip(self.sims, (cfg.seed, cfg.seed + PLAIN_SEED_OFFSET))
        ]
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
            raise ConfigError(
                f"training environment state must hold {len(self.sims)} simulator states"
            )
        self.observations = [s.load_state_dict(st) for s, st in zip(self.sims, sims)]
        self.obs = self._cat(self.observations)
        self.final_obs = self.obs

    @property
    def weights(self) -> RewardWeights:
        """The curriculum's current reward weights."""
        return self.sims[0].weights

    def step(self, action: np.ndarray) -> tuple[Any, ...]:
        """Commands ``(E, N, 2)`` (rad/s, m/s^2) -> (reward, done, episode_end, list of
        episode stats, weighted sum of each reward term over all aircraft of the step).
        With ``bootstrap_time_limit``, ``final_obs`` is then the observation before each
        ended episode's restart (the new one for the others)."""
        out, start, stats = [], 0, []
        term_sums = dict.fromkeys(TERMS, 0.0)
        w = self.weights.as_dict()
        for s in self.sims:
            res = s.step(action[start : start + s.num_envs])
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
        return (
            np.concatenate([r.reward for r in out]),
            np.concatenate([r.done for r in out]),
            np.concatenate([r.episode_end for r in out]),
            stats,
            term_sums,
        )
