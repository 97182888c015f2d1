"""Held-out scoring of the deterministic policy: validation during training and
checkpoint selection.

Every function flies the Beta mean of the actor (no exploration, no safety filter;
through its compiled forward pass, :class:`~controllers.fast_actor.FastActor`) on
episodes it draws itself (no autoreset), all in lockstep with one actor call per step,
and reports per set of episodes the mean C% (conformance), S% (completion), speed (kt),
I% (interventions) and the :func:`~layered_atm.metrics.selection_score`:

* :func:`validate_policy` - held-out single-corridor episodes (``eval_seed``), dense or
  plain;
* :func:`held_out_scores` - one metered episode on each of a list of networks;
* :func:`validate_transfer` - zero-shot on held-out junction chains and merges
  (:mod:`layered_atm.junction_chains`, ``transfer_seed``).

The flights run on the CPU whatever ``device`` the actor was trained on (the numpy
forward pass copies its weights); ``device`` is kept in the signatures for the callers.
"""

from __future__ import annotations

import numpy as np
import torch

from controllers.fast_actor import FastActor
from controllers.model import Actor
from controllers.train_config import TrainConfig
from layered_atm.config import EnvConfig
from layered_atm.junction_chains import junction_chains, junction_merges
from layered_atm.metrics import selection_score
from layered_atm.network import Network, load_network
from layered_atm.observations import Observation
from layered_atm.sim import BatchedCorridorSim


def _scores(
    sims: list[BatchedCorridorSim],
    obs: list[Observation],
    actor: Actor,
    steps: int,
) -> list[dict[str, float]]:
    """Fly the deterministic policy on each of ``sims`` (no autoreset) from its reset
    observation in ``obs`` for up to ``steps`` steps, all in lockstep with one actor call
    per step (so all the sims need the same number of aircraft per episode); per sim, the
    mean C%, S%, speed (kt), I% and the :func:`selection_score` over its episodes."""
    live = list(range(len(sims)))
    fast = FastActor(actor)
    for _ in range(steps):
        cmd = fast.aircraft_commands(
            *(
                np.concatenate([getattr(obs[i], k) for i in live])
                for k in ("vector", "neighbors", "neighbor_mask", "active", "turn_envelope_mps")
            )
        )
        start = 0
        for i in live:
            n = sims[i].num_envs
            obs[i] = sims[i].step(cmd[start : start + n]).obs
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
        out["score"] = selection_score(out["C"], out["S"], out["I"])
        rows.append(out)
    return rows


@torch.no_grad()
def validate_policy(
    actor: Actor,
    cfg: TrainConfig,
    device: torch.device,
    env_config: EnvConfig | None = None,
    episodes: int | None = None,
    seed: int | None = None,
) -> dict[str, float]:
    """Deterministic policy on ``episodes`` (default ``cfg.eval_episodes``) held-out
    single-corridor episodes of ``env_config`` (default ``cfg.env``, the dense
    randomization), seeded ``seed`` (default ``cfg.eval_seed``).

    Returns mean C%, S%, average speed (kt), I% and the :func:`selection_score`.
    """
    env_cfg = env_config or cfg.env
    n_ep = episodes or cfg.eval_episodes
    sd = seed if seed is not None else cfg.eval_seed
    sim = BatchedCorridorSim(
        load_network(cfg.network), cfg.num_agents, n_ep, config=env_cfg, seed=sd, autoreset=False
    )
    return _scores([sim], [sim.reset(sd)], actor, env_cfg.num_steps)[0]


@torch.no_grad()
def held_out_scores(
    actor: Actor, cfg: TrainConfig, networks: list[Network], num_agents: int, device: torch.device
) -> list[dict[str, float]]:
    """The deterministic policy flies one metered episode of ``cfg.transfer_episode_s``
    seconds with ``num_agents`` aircraft on each network, under the training dynamics,
    separation and sensing (``cfg.env``; every other episode setting the
    :class:`EnvConfig` default, but the paper's spawn rule, the distance check alone, by
    which the shipped checkpoints were selected), seeded by ``cfg.transfer_seed``: C%,
    S%, speed (kt), I% and the :func:`selection_score` per network."""
    env = cfg.env
    env_cfg = EnvConfig(
        dynamics=env.dynamics,
        episode_s=cfg.transfer_episode_s,
        separation_km=env.separation_km,
        max_neighbors=env.max_neighbors,
        sensing_radius_km=env.sensing_radius_km,
        spawn_lookahead_s=0.0,
    )
    sims = [
        BatchedCorridorSim(
            net, num_agents, 1, config=env_cfg, seed=cfg.transfer_seed, autoreset=False
        )
        for net in networks
    ]
    return _scores(sims, [sim.reset(cfg.transfer_seed) for sim in sims], actor, env_cfg.num_steps)


def validate_transfer(actor: Actor, cfg: TrainConfig, device: torch.device) -> dict[str, float]:
    """Zero-shot validation (:func:`held_out_scores`) on ``cfg.transfer_chains`` held-out
    junction chains with ``cfg.transfer_agents`` aircraft each and ``cfg.transfer_merges``
    held-out merges with ``cfg.transfer_merge_agents`` each
    (:mod:`layered_atm.junction_chains`). Means over all these networks of C%, S%, speed
    (kt), I% and the score; with merges, also ``chains_score``, ``merges_score`` and
    ``merges_I``."""
    chains = held_out_scores(
        actor,
        cfg,
        junction_chains(cfg.transfer_chains, cfg.transfer_seed),
        cfg.transfer_agents,
        device,
    )
    merges = (
        held_out_scores(
            actor,
            cfg,
            junction_merges(cfg.transfer_merges, cfg.transfer_seed),
            cfg.transfer_merge_agents,
            device,
        )
        if cfg.transfer_merges
        else []
    )
    rows = chains + merges
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    if merges:
        out.update(
            chains_score=float(np.mean([r["score"] for r in chains])),
            merges_score=float(np.mean([r["score"] for r in merges])),
            merges_I=float(np.mean([r["I"] for r in merges])),
        )
    return out
