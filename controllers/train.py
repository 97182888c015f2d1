"""Graph MAPPO with a reward curriculum: how the flow-shaping policy is trained (paper
Sec. IV-C). CleanRL style: read it top to bottom.

:func:`train` seeds the torch, numpy and Python generators with ``seed``, builds the
actor and critic (:mod:`controllers.model`) and Adam over both, optionally warm-starts
the actor by behaviour cloning (:mod:`controllers.behaviour_cloning`), then runs
``num_updates`` updates of four steps on the training environment
(:class:`~controllers.training_env.MixedSim`: ``num_envs`` single-corridor episodes x
``num_agents`` aircraft, each episode auto-resets):

1. :func:`collect_rollout` - ``rollout_steps`` steps with actions sampled from the
   actor's Beta (clamped into (1e-6, 1 - 1e-6); with ``fast_rollouts`` its parameters
   from the compiled forward pass, :mod:`controllers.fast_actor`), the critic's values,
   the reward (the simulator's, :mod:`layered_atm.rewards`, under the curriculum's
   current weights; with ``bootstrap_time_limit`` plus ``gamma V(s_last)`` for aircraft
   cut off by the time limit, :func:`bootstrap_truncated`), and each reward term's
   weighted sum (logged as ``reward/<term>``: the terms sum to the reward trained on);
2. :func:`advantages` - per-agent GAE(``gamma``, ``gae_lambda``) and returns, which
   update the running value normalization (:class:`ValueNorm`, MAPPO);
3. :func:`ppo_update` - ``update_epochs`` x ``num_minibatches`` minibatches of groups of
   one episode's aircraft at one step: clipped PPO objective on per-minibatch normalized
   advantages, value loss on normalized returns, entropy bonus, optional imitation term
   (``bc_coef``), gradient-norm clipping, optional early stop at ``target_kl``; the
   first ``critic_warmup_updates`` updates train the critic only;
4. log, validate, checkpoint - one ``progress.csv`` row (:data:`LOG_FIELDS`; optional
   TensorBoard), every ``eval_every`` updates validation of the deterministic policy
   (:mod:`controllers.held_out`) and ``best.pt`` (best selection score once the
   curriculum has reached its final weights), every ``checkpoint_every`` updates
   ``last.pt`` and the training state (:mod:`controllers.train_state`) for an exact
   resume.

The learning rate anneals linearly to 0 (``anneal_lr``); the curriculum's progress is
``update / num_updates``.

Units: the policy outputs SI commands (rad/s, m/s^2); ``time_s`` is wall-clock seconds
in the training loop, ``sps_agent`` agent-steps per second.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import random
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from controllers.behaviour_cloning import BC_MSE_SCALE, behaviour_clone, teacher
from controllers.checkpoint import save_policy_checkpoint
from controllers.fast_actor import FastActor
from controllers.held_out import validate_policy, validate_transfer
from controllers.model import Actor, Critic, ModelConfig, obs_tensors
from controllers.policy import load_policy
from controllers.rule_based import RuleBasedController
from controllers.threads import torch_threads
from controllers.train_config import TrainConfig
from controllers.train_state import (
    LEGACY_TRAIN_STATE_FILE,
    TRAIN_STATE_FILE,
    arrays,
    read_train_state,
    rng_state,
    set_rng_state,
    tensors,
    write_train_state,
)
from controllers.training_env import TRAINING_TERMS, MixedSim
from layered_atm.observations import NEIGHBOR_DIM, OBS_DIM
from layered_atm.validation import ConfigError

LOG_FIELDS = [
    "update",
    "env_steps",
    "agent_steps",
    "time_s",
    "sps_agent",
    "lr",
    "progress",
    "w_separation",
    "w_collision",
    "episode_return",
    "train_C",
    "train_S",
    "train_I",
    "train_speed_kt",
    "episodes",
    "pg_loss",
    "v_loss",
    "entropy",
    "approx_kl",
    "clipfrac",
    "explained_var",
    "val_C",
    "val_S",
    "val_I",
    "val_speed_kt",
    "val_score",
    "val_paper_C",
    "val_paper_S",
    "val_paper_I",
    "val_paper_speed_kt",
    "val_transfer_C",
    "val_transfer_S",
    "val_transfer_I",
    "val_transfer_speed_kt",
    "val_transfer_score",
    "best_score",
    # each reward term (weighted, as trained on) per active aircraft-step of the rollout
    *(f"reward/{k}" for k in TRAINING_TERMS),
]
# metrics of the recently ended training episodes (training-env columns of the log)
RECENT_KEYS = (
    "conformance_pct",
    "completion_pct",
    "avg_speed_kt",
    "intervention_pct",
    "intervention_exact_pct",
    "episode_return",
)
LOSS_KEYS = ("pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac")


# ============================================================================ setup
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
    """``"auto"``: cuda if available, else cpu; ``"cuda"`` without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device='cuda' requested but no CUDA device is available")
    return torch.device(name)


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


@dataclass
class Learner:
    """What the updates change: actor, critic, Adam over both (``params``: the actor's
    parameters, then the critic's) and the value normalizer."""

    actor: Actor
    critic: Critic
    params: list[nn.Parameter]
    optim: torch.optim.Adam
    vnorm: ValueNorm

    @classmethod
    def create(cls, mc: ModelConfig, lr: float, device: torch.device) -> Learner:
        """Fresh networks (from the torch generator's current state) and optimizer."""
        actor, critic = Actor(mc).to(device), Critic(mc).to(device)
        params = list(actor.parameters()) + list(critic.parameters())
        return cls(
            actor,
            critic,
            params,
            torch.optim.Adam(params, lr=lr, eps=1e-5, foreach=True),
            ValueNorm(),
        )


@dataclass
class RunState:
    """Where the run stands between updates (saved in the training state)."""

    update: int = 0  # updates done
    best_score: float = -math.inf
    elapsed_s: float = 0.0  # seconds in the training loop before this call
    losses: list[dict[str, float]] = field(default_factory=list)
    recent: dict[str, deque] = field(
        default_factory=lambda: {k: deque(maxlen=64) for k in RECENT_KEYS}
    )


def _initial_actor(cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """The actor weights of ``cfg.init_policy``; :class:`ConfigError` naming
    ``init_policy`` if its architecture differs from the run's."""
    pol = load_policy(cfg.init_policy)
    want = cfg.model_config
    have = dataclasses.replace(pol.model_config, reflection_symmetric=want.reflection_symmetric)
    if have != want:
        diff = [
            f.name
            for f in dataclasses.fields(want)
            if getattr(have, f.name) != getattr(want, f.name)
        ]
        raise ConfigError(
            f"init_policy={cfg.init_policy!r}: its model differs from the run's in "
            f"{', '.join(diff)} (set the run's model settings to the policy's)"
        )
    return pol.actor.state_dict()


def _anchor_actor(cfg: TrainConfig, device: torch.device) -> Actor | None:
    """The frozen actor of ``init_policy`` whose Beta means label the imitation term
    (``bc_target: init_policy``), or None."""
    if not (cfg.bc_coef and cfg.bc_target == "init_policy"):
        return None
    anchor = Actor(cfg.model_config).to(device)
    anchor.load_state_dict(_initial_actor(cfg), strict=True)
    anchor.eval()
    for q in anchor.parameters():
        q.requires_grad_(False)
    return anchor


def _start_anew(
    cfg: TrainConfig, out: Path, learner: Learner, device: torch.device
) -> tuple[MixedSim, RunState]:
    """A new run in ``out`` (an old pickle state there is removed): behaviour cloning if
    asked for (``behaviour_cloning.json``), the training environment, an empty log."""
    (out / LEGACY_TRAIN_STATE_FILE).unlink(missing_ok=True)
    if cfg.bc_steps and not cfg.init_policy:
        bc = behaviour_clone(learner.actor, cfg, device)
        (out / "behaviour_cloning.json").write_text(_json(bc))
    sim = MixedSim(cfg)
    with open(out / "progress.csv", "w", newline="") as f:
        csv.DictWriter(f, LOG_FIELDS).writeheader()
    return sim, RunState()


def _resume(cfg: TrainConfig, out: Path, learner: Learner) -> tuple[MixedSim, RunState]:
    """The interrupted run in ``out``, restored exactly (:mod:`controllers.train_state`);
    the log is cut back to the updates it had done."""
    st = read_train_state(out)
    if st["train_config"] != cfg.to_dict():
        diff = _differences(st["train_config"], cfg.to_dict())
        raise ConfigError(f"--resume: config differs from the interrupted run in {diff}")
    sim = MixedSim(cfg)
    run = RunState()
    try:
        learner.actor.load_state_dict(st["actor"])
        learner.critic.load_state_dict(st["critic"])
        learner.optim.load_state_dict(st["optim"])
        vn = learner.vnorm
        vn.mean, vn.var, vn.count = (float(st["vnorm"][k]) for k in ("mean", "var", "count"))
        sim.load_state_dict(arrays(st["sim"]))
        for k in RECENT_KEYS:
            run.recent[k].extend(arrays(st["recent"][k]))
        set_rng_state(st["rng"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ConfigError(
            f"--resume: training state {str(out / TRAIN_STATE_FILE)!r} does not "
            f"fit this run ({type(exc).__name__}: {first})"
        ) from None
    run.update, run.best_score, run.elapsed_s = st["update"], st["best_score"], st["elapsed_s"]
    run.losses = st["losses"]
    _truncate_csv(out / "progress.csv", run.update)
    return sim, run


# ============================================================================ 1. rollout
@dataclass
class Rollout:
    """One rollout, indexed (time, episode, agent): observations (``vec``, ``nb``,
    ``mask``), the active mask ``act``, unit actions ``x``, the rule-based controller's
    commands as unit actions ``label`` (only with ``bc_coef``), log-probabilities
    ``logp``, the critic's time input ``time``; and in numpy the values ``val``,
    rewards ``rew`` and ``term`` (1 where the agent's trajectory ends at that step)."""

    vec: torch.Tensor
    nb: torch.Tensor
    mask: torch.Tensor
    act: torch.Tensor
    x: torch.Tensor
    label: torch.Tensor | None
    logp: torch.Tensor
    time: torch.Tensor
    val: np.ndarray
    rew: np.ndarray
    term: np.ndarray

    @classmethod
    def allocate(cls, cfg: TrainConfig, device: torch.device) -> Rollout:
        T, E, N, K = cfg.rollout_steps, cfg.num_envs, cfg.num_agents, cfg.env.max_neighbors
        return cls(
            vec=torch.zeros((T, E, N, OBS_DIM), device=device),
            nb=torch.zeros((T, E, N, K, NEIGHBOR_DIM), device=device),
            mask=torch.zeros((T, E, N, K), dtype=torch.bool, device=device),
            act=torch.zeros((T, E, N), dtype=torch.bool, device=device),
            x=torch.zeros((T, E, N, 2), device=device),
            label=torch.zeros((T, E, N, 2), device=device) if cfg.bc_coef else None,
            logp=torch.zeros((T, E, N), device=device),
            time=torch.zeros((T, E), device=device),
            val=np.zeros((T, E, N), dtype=np.float32),
            rew=np.zeros((T, E, N), dtype=np.float32),
            term=np.zeros((T, E, N), dtype=np.float32),
        )


def bootstrap_truncated(
    reward: np.ndarray,
    active: np.ndarray,
    done: np.ndarray,
    episode_end: np.ndarray,
    last_value: np.ndarray,
    gamma: float,
) -> np.ndarray:
    """Rewards ``(E, N)`` of a step whose ended episodes are cut off, not finished:
    ``r + gamma V(s_last)`` for each aircraft active during the step, not done by it, in
    an episode that ended (``episode_end (E,)``); ``r`` elsewhere. The transition then
    counts as terminal, so the return is ``r + gamma V(s_last)`` (time-limit bootstrap)."""
    cut = active & ~done & episode_end[:, None]
    return np.where(cut, reward + gamma * last_value, reward).astype(reward.dtype)


@torch.no_grad()
def collect_rollout(
    sim: MixedSim,
    learner: Learner,
    buf: Rollout,
    cfg: TrainConfig,
    device: torch.device,
    rule: RuleBasedController | None,
    recent: dict[str, deque],
    anchor: Actor | None = None,
) -> tuple[dict[str, float], np.ndarray]:
    """Fill ``buf`` with ``rollout_steps`` steps of ``sim`` (module docstring, step 1) and
    add the ended episodes' metrics to ``recent``. Returns the weighted sum of each
    reward term over the rollout's aircraft-steps and the critic's values ``(E, N)`` of
    the observation after it."""
    actor, critic, vnorm = learner.actor, learner.critic, learner.vnorm
    E, N = cfg.num_envs, cfg.num_agents
    actor.eval()
    critic.eval()
    fast = cfg.fast_rollouts and device.type == "cpu"  # snapshots of the current weights
    fast_actor = FastActor(actor, threads=1) if fast else None
    fast_anchor = FastActor(anchor, threads=1) if fast and anchor is not None else None
    term_sum = dict.fromkeys(TRAINING_TERMS, 0.0)
    for t in range(cfg.rollout_steps):
        pre = sim.obs  # observation the action is taken from
        v, nb, m, act = obs_tensors(pre, device)
        buf.vec[t], buf.nb[t], buf.mask[t], buf.act[t] = v, nb, m, act
        buf.time[t] = tf = torch.as_tensor(sim.time_frac, device=device)
        rows = (v.flatten(0, 1), nb.flatten(0, 1), m.flatten(0, 1))
        if fast_actor is None:
            d = actor.dist(*rows)
        else:
            ab = torch.from_numpy(fast_actor.beta_parameters(*(r.numpy() for r in rows)))
            d = torch.distributions.Beta(ab[:, :2], ab[:, 2:], validate_args=False)
        x = d.sample().clamp(1e-6, 1.0 - 1e-6)
        buf.x[t] = x.view(E, N, 2)
        buf.logp[t] = d.log_prob(x).sum(-1).view(E, N)
        buf.val[t] = vnorm.denormalize(critic(v, nb, m, act, tf).cpu().numpy())
        env_v = torch.as_tensor(
            pre["turn_envelope_mps"], dtype=torch.float32, device=device
        ).flatten()
        cmd = actor.to_command(x, v.flatten(0, 1), env_v).view(E, N, 2)
        cmd = cmd * act.unsqueeze(-1)
        if fast_anchor is not None:  # the initial policy's Beta mean, as a label
            mean = fast_anchor.unit_action(*(r.numpy() for r in rows))
            buf.label[t] = torch.from_numpy(mean).view(E, N, 2)
        elif anchor is not None:
            buf.label[t] = anchor.dist(*rows).mean.view(E, N, 2)
        elif buf.label is not None:  # the rule-based controller's command, as a label
            rule_cmd = np.concatenate([rule.act(o) for o in sim.observations])
            buf.label[t] = actor.to_unit(
                torch.as_tensor(rule_cmd, dtype=torch.float32, device=device), v, env_v.view(E, N)
            )
        rew, done, ep_end, stats_list, sums = sim.step(cmd.cpu().numpy().astype(np.float64))
        buf.rew[t] = rew
        for k, total in sums.items():
            term_sum[k] += total
        buf.term[t] = done | ep_end[:, None]
        if cfg.bootstrap_time_limit and ep_end.any():
            fv, fnb, fm, fact = obs_tensors(sim.final_obs, device)
            v_last = vnorm.denormalize(critic(fv, fnb, fm, fact, tf).cpu().numpy())
            buf.rew[t] = bootstrap_truncated(
                buf.rew[t], act.cpu().numpy(), done, ep_end, v_last, cfg.gamma
            )
        for est in stats_list:
            for k, a in est.items():
                recent[k].append(a)
    v, nb, m, act = obs_tensors(sim.obs, device)
    tf = torch.as_tensor(sim.time_frac, device=device)
    next_val = vnorm.denormalize(critic(v, nb, m, act, tf).cpu().numpy())
    return term_sum, next_val


# ============================================================================ 2. advantages
def advantages(
    buf: Rollout, next_val: np.ndarray, cfg: TrainConfig, vnorm: ValueNorm
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-agent GAE over the rollout (zero where the agent is inactive), bootstrapped
    from ``next_val`` after its last step; the returns update ``vnorm``. Returns the
    active mask, the advantages and the returns, each ``(T, E, N)``."""
    active = buf.act.cpu().numpy()
    T = cfg.rollout_steps
    adv = np.zeros(active.shape, dtype=np.float32)
    last = np.zeros(active.shape[1:], dtype=np.float32)
    for t in reversed(range(T)):
        nv = next_val if t == T - 1 else buf.val[t + 1]
        nonterm = 1.0 - buf.term[t]
        delta = buf.rew[t] + cfg.gamma * nv * nonterm - buf.val[t]
        last = delta + cfg.gamma * cfg.gae_lambda * nonterm * last
        last = np.where(active[t], last, 0.0).astype(np.float32)
        adv[t] = last
    ret = adv + buf.val
    vnorm.update(ret[active])
    return active, adv, ret


def explained_variance(returns: np.ndarray, values: np.ndarray) -> float:
    """``1 - Var(returns - values) / Var(returns)`` (NaN without variance)."""
    if not (returns.size and np.var(returns) > 0):
        return float("nan")
    return float(1 - np.var(returns - values) / np.var(returns))


# ============================================================================ 3. PPO update
def ppo_update(
    learner: Learner,
    buf: Rollout,
    adv: np.ndarray,
    ret: np.ndarray,
    cfg: TrainConfig,
    device: torch.device,
    critic_only: bool,
) -> dict[str, float]:
    """The PPO epochs on the rollout (module docstring, step 3); ``critic_only``: the
    loss is the value loss alone (critic warm-up). Returns the mean of each of
    :data:`LOSS_KEYS` over the minibatches (NaN if none ran)."""
    actor, critic, optim = learner.actor, learner.critic, learner.optim
    t_adv = torch.as_tensor(adv, device=device)
    t_ret_n = torch.as_tensor(learner.vnorm.normalize(ret), dtype=torch.float32, device=device)
    actor.train()
    critic.train()
    G = cfg.rollout_steps * cfg.num_envs  # groups of N agents (one episode at one time step)
    f_vec, f_nb, f_mask, f_act = (
        buf.vec.flatten(0, 1),
        buf.nb.flatten(0, 1),
        buf.mask.flatten(0, 1),
        buf.act.flatten(0, 1),
    )
    f_time = buf.time.flatten(0, 1)
    f_label = buf.label.flatten(0, 1) if buf.label is not None else None
    f_x, f_logp, f_adv, f_ret = (
        buf.x.flatten(0, 1),
        buf.logp.flatten(0, 1),
        t_adv.flatten(0, 1),
        t_ret_n.flatten(0, 1),
    )
    mb = G // cfg.num_minibatches
    stats: dict[str, list[float]] = {k: [] for k in LOSS_KEYS}
    for _epoch in range(cfg.update_epochs):
        perm = torch.randperm(G, device=device)
        kl_stop = False
        for i in range(cfg.num_minibatches):
            idx = perm[i * mb : (i + 1) * mb]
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
            if critic_only:  # the actor waits for the critic
                loss = cfg.vf_coef * v_loss
            optim.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(learner.params, cfg.max_grad_norm, foreach=True)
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
    return {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}


# ============================================================================ 4. log, validate
def training_row(
    cfg: TrainConfig,
    n_done: int,
    elapsed: float,
    lr: float,
    progress: float,
    sim: MixedSim,
    losses: dict[str, float],
    explained_var: float,
    term_sum: dict[str, float],
    n_active: int,
    recent: dict[str, deque],
) -> dict[str, Any]:
    """The ``progress.csv`` row of an update (every :data:`LOG_FIELDS` key; validation
    columns empty): counts, time, schedule, curriculum weights, losses, each reward term
    per active aircraft-step, and the means over the last ``log_window_episodes`` ended
    training episodes."""
    w = sim.weights
    N = cfg.num_agents
    row = {k: "" for k in LOG_FIELDS}
    row.update(
        update=n_done,
        env_steps=n_done * cfg.batch_steps,
        agent_steps=n_done * cfg.batch_steps * N,
        time_s=round(elapsed, 2),
        sps_agent=round(n_done * cfg.batch_steps * N / max(elapsed, 1e-9)),
        lr=lr,
        progress=round(progress, 5),
        w_separation=w.separation,
        w_collision=w.collision,
        explained_var=explained_var,
        **losses,
    )
    n_act = max(n_active, 1)
    row.update({f"reward/{k}": v / n_act for k, v in term_sum.items()})
    if recent["completion_pct"]:
        cat = {k: np.concatenate(list(v))[-cfg.log_window_episodes :] for k, v in recent.items()}
        row.update(
            episode_return=float(np.nanmean(cat["episode_return"])),
            train_C=float(np.nanmean(cat["conformance_pct"])),
            train_S=float(np.nanmean(cat["completion_pct"])),
            train_I=float(np.nanmean(cat["intervention_pct"])),
            train_speed_kt=float(np.nanmean(cat["avg_speed_kt"])),
            episodes=len(cat["completion_pct"]),
        )
    return row


def validate(
    actor: Actor,
    cfg: TrainConfig,
    device: torch.device,
    transfer: bool,
) -> tuple[dict[str, Any], dict[str, Any], float]:
    """Validation after an update: the deterministic policy on the dense and the plain
    held-out episodes, and with ``transfer`` on the held-out networks
    (:mod:`controllers.held_out`). Returns the log columns, the metrics for a checkpoint
    and the selection score (the transfer one where flown, else the dense one)."""
    actor.eval()
    val = validate_policy(actor, cfg, device)
    valp = validate_policy(actor, cfg, device, env_config=cfg.plain_env)
    cols = dict(
        val_C=val["C"],
        val_S=val["S"],
        val_I=val["I"],
        val_speed_kt=val["speed_kt"],
        val_score=val["score"],
        val_paper_C=valp["C"],
        val_paper_S=valp["S"],
        val_paper_I=valp["I"],
        val_paper_speed_kt=valp["speed_kt"],
    )
    metrics: dict[str, Any] = {"validation_dense": val, "validation_paper": valp}
    score = val["score"]
    if transfer:
        valt = validate_transfer(actor, cfg, device)
        cols.update(
            val_transfer_C=valt["C"],
            val_transfer_S=valt["S"],
            val_transfer_I=valt["I"],
            val_transfer_speed_kt=valt["speed_kt"],
            val_transfer_score=valt["score"],
        )
        metrics["validation_transfer"] = valt
        score = valt["score"]
    return cols, metrics, score


# ============================================================================ train
@dataclass
class TrainResult:
    """What :func:`train` returns: the trained actor, configs and the last log row."""

    actor: Actor
    model_config: ModelConfig
    train_config: TrainConfig
    last_row: dict[str, Any]
    out_dir: Path
    losses: list[dict[str, float]]


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    stop_after_updates: int | None = None,
) -> TrainResult:
    """Train the policy (module docstring); write checkpoints and logs to ``out_dir``.

    ``resume``: continue from ``out_dir/train_state.pt`` exactly where it stopped;
    :class:`ConfigError` if it is missing, unreadable, from another config, or only the
    old ``train_state.pkl`` is there (never unpickled: start anew).
    ``stop_after_updates``: stop (after checkpointing) once this many updates in total
    are done (used to test interruption and resume).
    """
    cfg.validate()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    set_threads(cfg.torch_threads, cfg.sim_threads)
    device = select_device(cfg.device)
    mc = cfg.model_config
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    learner = Learner.create(mc, cfg.lr, device)
    if cfg.init_policy and not resume:
        learner.actor.load_state_dict(_initial_actor(cfg), strict=True)
    anchor = _anchor_actor(cfg, device)
    sim, run = _resume(cfg, out, learner) if resume else _start_anew(cfg, out, learner, device)
    (out / "train_config.json").write_text(_json(cfg.to_dict()))
    tb = _tensorboard(out) if cfg.tensorboard else None
    num_updates = cfg.num_updates
    stop = num_updates if stop_after_updates is None else min(num_updates, stop_after_updates)
    bar = None
    if cfg.progress_bar:
        from tqdm import tqdm

        bar = tqdm(
            total=num_updates * cfg.batch_steps,
            initial=run.update * cfg.batch_steps,
            unit="step",
            dynamic_ncols=True,
        )
    buf = Rollout.allocate(cfg, device)
    rule = teacher(cfg) if cfg.bc_coef and anchor is None else None
    # the score counts only once the curriculum has reached its final weights
    final_from = max(cfg.curriculum.collision_window[1], 0.0) - 1e-9
    elapsed0, t_start = run.elapsed_s, time.time()
    row: dict[str, Any] = {}
    for update in range(run.update, stop):
        progress = update / num_updates
        sim.set_training_progress(progress)
        lr = cfg.lr * (1.0 - progress) if cfg.anneal_lr else cfg.lr
        for g in learner.optim.param_groups:
            g["lr"] = lr

        term_sum, next_val = collect_rollout(
            sim, learner, buf, cfg, device, rule, run.recent, anchor
        )
        active, adv, ret = advantages(buf, next_val, cfg, learner.vnorm)
        with torch_threads(cfg.update_threads):
            losses = ppo_update(
                learner, buf, adv, ret, cfg, device, critic_only=update < cfg.critic_warmup_updates
            )
        run.losses.append(losses)
        expl = explained_variance(ret[active], buf.val[active])

        n_done = update + 1
        elapsed = elapsed0 + time.time() - t_start
        row = training_row(
            cfg,
            n_done,
            elapsed,
            lr,
            progress,
            sim,
            losses,
            expl,
            term_sum,
            int(active.sum()),
            run.recent,
        )
        is_last = n_done == num_updates
        if n_done % cfg.eval_every == 0 or is_last:
            final = progress >= final_from
            cols, metrics, score = validate(
                learner.actor, cfg, device, cfg.select_by == "transfer" and (final or is_last)
            )
            row.update(cols)
            if score > run.best_score and final or (is_last and run.best_score == -math.inf):
                run.best_score = score
                save_policy_checkpoint(
                    out / "best.pt",
                    learner.actor,
                    mc,
                    cfg.to_dict(),
                    {"update": n_done, "env_steps": n_done * cfg.batch_steps, **metrics},
                )
        row["best_score"] = run.best_score if math.isfinite(run.best_score) else ""
        with open(out / "progress.csv", "a", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writerow(row)
        if tb is not None:
            for k, v in row.items():
                if k != "update" and isinstance(v, (int, float)) and not isinstance(v, bool):
                    tb.add_scalar(k, v, n_done * cfg.batch_steps)
            for name, val_w in sim.weights.as_dict().items():
                tb.add_scalar(f"curriculum/{name}", val_w, n_done * cfg.batch_steps)
        if bar is not None:
            bar.update(cfg.batch_steps)
            bar.set_postfix(
                ret=_fmt(row["episode_return"]),
                C=_fmt(row["train_C"]),
                S=_fmt(row["train_S"]),
                I=_fmt(row["train_I"], 2),
                refresh=False,
            )
        if n_done % cfg.checkpoint_every == 0 or is_last or n_done == stop:
            save_policy_checkpoint(
                out / "last.pt", learner.actor, mc, cfg.to_dict(), {"update": n_done}
            )
            write_train_state(
                out,
                {
                    "update": n_done,
                    "best_score": run.best_score,
                    "elapsed_s": elapsed,
                    "train_config": cfg.to_dict(),
                    "actor": learner.actor.state_dict(),
                    "critic": learner.critic.state_dict(),
                    "optim": learner.optim.state_dict(),
                    "vnorm": {
                        "mean": learner.vnorm.mean,
                        "var": learner.vnorm.var,
                        "count": learner.vnorm.count,
                    },
                    "sim": tensors(sim.state_dict()),
                    "rng": rng_state(),
                    "losses": run.losses,
                    "recent": {k: tensors(list(v)) for k, v in run.recent.items()},
                },
            )
    if bar is not None:
        bar.close()
    if tb is not None:
        tb.close()
    learner.actor.eval()
    return TrainResult(learner.actor, mc, cfg, row, out, run.losses)


# ============================================================================ small utils
def _fmt(v: Any, nd: int = 1) -> str:  # noqa: ANN401
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def _json(d: dict[str, Any]) -> str:
    return json.dumps(d, indent=2, sort_keys=True, default=float)


def _differences(a: Any, b: Any, path: str = "") -> list[str]:  # noqa: ANN401
    """Dotted paths of the leaves where the nested mappings ``a`` and ``b`` differ."""
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [] if a == b else [path]
    return [
        d
        for k in sorted(set(a) | set(b), key=str)
        for d in _differences(a.get(k), b.get(k), f"{path}.{k}" if path else str(k))
    ]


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
