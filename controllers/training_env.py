"""The training environment: groups of single-corridor episodes stepped together.

:class:`MixedSim` holds one :class:`~layered_atm.sim.BatchedCorridorSim` per group of
:attr:`TrainConfig.env_groups <controllers.train_config.TrainConfig.env_groups>`: dense
and plain nominal episodes (``env`` with its dense randomization, ``env`` with
``plain_single``), then, with ``off_nominal.share > 0``, the same two in the off-nominal
world; each seeded ``seed`` plus its group's offset, all with the run's reward config and
curriculum. They step in lockstep and their arrays are concatenated along the episode
axis; each episode auto-resets on its own.

With ``TrainConfig.filter = "cbf"`` the commands pass through the CBF safety filter
(:func:`layered_atm.stack.apply_filter`, each group's observation, the sensed world where
there is one) before the simulator executes them, and each aircraft's reward gets
``weight x filter_correction``, the term being minus the correction's size
(:func:`safety.cbf_filter.command_change`; 0 without the filter).

The ``active`` mask the learner reads is the aircraft the policy flies: active and
cooperative (a non-cooperative aircraft's executed command is not the policy's, so its
steps are left out of the loss; the others still see it as a neighbour).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers.train_config import TrainConfig
from layered_atm.network import load_network
from layered_atm.observations import Observation
from layered_atm.rewards import TERMS, TRAINER_TERMS, RewardWeights
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import apply_filter
from layered_atm.validation import ConfigError
from safety.cbf_filter import CBFConfig, CBFFilter, command_change

# the simulator's reward terms and the trainer's own
TRAINING_TERMS = TERMS + TRAINER_TERMS


class MixedSim:
    """The groups of training episodes of ``cfg`` (module docstring)."""

    def __init__(self, cfg: TrainConfig) -> None:
        net = load_network(cfg.network)
        kw = dict(
            reward_config=cfg.reward, curriculum=cfg.curriculum, final_obs=cfg.bootstrap_time_limit
        )
        self.bootstrap = cfg.bootstrap_time_limit
        groups = cfg.env_groups
        self.sims = [
            BatchedCorridorSim(net, cfg.num_agents, n, config=env, seed=cfg.seed + off, **kw)
            for env, n, off in groups
        ]
        self.observations = [s.reset(cfg.seed + off) for s, (_, _, off) in zip(self.sims, groups)]
        self.obs = self._cat(self.observations)
        self.final_obs = self.obs
        self.dynamics = cfg.env.dynamics
        self.filter = None
        if cfg.filter == "cbf":
            self.filter = CBFFilter(
                CBFConfig(
                    dynamics=self.dynamics,
                    evasion=cfg.filter_evasion,
                    evade_trigger=cfg.filter_evade_trigger,
                    gamma=cfg.filter_gamma,
                    barrier=cfg.filter_barrier,
                    off_nominal=any(env.off_nominal for env, _, _ in groups),
                )
            )

    def _cat(self, obs: list[Observation]) -> dict[str, np.ndarray]:
        keys = ("vector", "neighbors", "neighbor_mask", "turn_envelope_mps")
        out = {k: np.concatenate([getattr(o, k) for o in obs]) for k in keys}
        out["active"] = np.concatenate(
            [
                o.active & ~s.noncoop if s.world and s.config.noncooperative.enabled else o.active
                for s, o in zip(self.sims, obs)
            ]
        )
        return out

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
        """Commands ``(E, N, 2)`` (rad/s, m/s^2; the policy's, before any filter) ->
        (reward, done, episode_end, list of episode stats, weighted sum of each reward term
        of :data:`TRAINING_TERMS` over all aircraft of the step).
        With ``bootstrap_time_limit``, ``final_obs`` is then the observation before each
        ended episode's restart (the new one for the others)."""
        out, start, stats = [], 0, []
        term_sums = dict.fromkeys(TRAINING_TERMS, 0.0)
        w = self.weights.as_dict()
        for s, pre in zip(self.sims, self.observations):
            cmd = action[start : start + s.num_envs]
            start += s.num_envs
            correction = None
            if self.filter is not None:
                certified, _ = apply_filter(self.filter, pre, cmd)
                d = certified - cmd
                correction = -np.where(
                    pre.active, command_change(d[..., 0], d[..., 1], self.dynamics), 0.0
                )
                cmd = certified
            res = s.step(cmd)
            if correction is not None:
                res.reward = res.reward + w["filter_correction"] * correction
                res.reward_terms["filter_correction"] = correction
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
