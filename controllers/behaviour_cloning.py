"""Warm start: clone the rule-based controller into the actor before PPO.

:func:`behaviour_clone` follows the ``bc_*`` fields of
:class:`~controllers.train_config.TrainConfig`:

1. **Data.** ``bc_steps`` steps of the training distribution (:class:`MixedSim`, seeds
   ``seed + BC_SEED_OFFSET``: not the PPO episodes) flown by
   :class:`~controllers.rule_based.RuleBasedController` with Gaussian noise of
   ``bc_noise`` x half the actuator range on the executed command. Each active
   aircraft's state is labelled with the controller's noise-free command mapped into
   the actor's unit action space (:meth:`~controllers.model.Actor.to_unit`), kept inside
   [0.01, 0.99], so the recoveries from the noise are in the data.
2. **Fit.** ``bc_epochs`` epochs of Adam (``bc_lr``, minibatches of ``bc_minibatch``,
   gradient norm clipped to ``max_grad_norm``) on the actor only. Loss: squared error
   of the Beta mean, in units of :data:`BC_MSE_SCALE`, plus ``bc_nll`` x ``-log
   Beta(x_label)``.
3. **DAgger** (``bc_dagger_rounds`` rounds): ``bc_steps`` steps of fresh episodes flown
   by the actor's own samples, labelled by the rule, added to the data; then
   ``bc_dagger_epochs`` epochs refitting on all of it.

Each fit is followed by validation (:mod:`controllers.held_out`: dense, and transfer
with ``select_by: transfer``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from controllers.held_out import validate_policy, validate_transfer
from controllers.model import Actor, obs_tensors
from controllers.rule_based import RuleBasedController, RuleParams
from controllers.threads import torch_threads
from controllers.train_config import TrainConfig
from controllers.training_env import MixedSim

BC_SEED_OFFSET = 104_729  # the cloning episodes are not the PPO episodes
BC_MSE_SCALE = 0.01  # squared error of the Beta mean, in units of 0.1 of the unit range


def teacher(cfg: TrainConfig) -> RuleBasedController:
    """The rule-based controller that labels the cloning data and the imitation term."""
    params = RuleParams(follow_braking_bound=cfg.bc_teacher_braking_bound)
    return RuleBasedController(cfg.env.dynamics, params)


def behaviour_clone(actor: Actor, cfg: TrainConfig, device: torch.device) -> dict[str, Any]:
    """Warm-start ``actor`` by cloning the rule-based controller (module docstring);
    returns the sample count, the loss per epoch, the validation afterwards and, with
    DAgger, the same per round (``dagger_rounds``)."""
    rule = teacher(cfg)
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
            env_v = torch.as_tensor(
                sim.obs["turn_envelope_mps"], dtype=torch.float32, device=device
            )
            label = actor.to_unit(
                torch.as_tensor(cmd, dtype=torch.float32, device=device), v, env_v
            )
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

    optim = torch.optim.Adam(actor.parameters(), lr=cfg.bc_lr, foreach=True)

    def fit(epochs: int) -> list[float]:
        """Fit the actor to all the data for ``epochs`` epochs (on ``update_threads``
        torch threads); the loss per epoch."""
        with torch_threads(cfg.update_threads):
            return fit_epochs(epochs)

    def fit_epochs(epochs: int) -> list[float]:
        vec, nb, mask, x = (torch.cat(data[k]) for k in ("vec", "nb", "mask", "x"))
        x = x.clamp(0.01, 0.99)
        losses = []
        actor.train()
        for _epoch in range(epochs):
            perm = torch.randperm(len(x), generator=gen).to(device)
            total = 0.0
            for i in range(0, len(x), cfg.bc_minibatch):
                idx = perm[i : i + cfg.bc_minibatch]
                d = actor.dist(vec[idx], nb[idx], mask[idx])
                loss = ((d.mean - x[idx]) ** 2).sum(-1).mean() / BC_MSE_SCALE
                if cfg.bc_nll:
                    loss = loss - cfg.bc_nll * d.log_prob(x[idx]).sum(-1).mean()
                optim.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(actor.parameters(), cfg.max_grad_norm, foreach=True)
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
            rounds.append(
                {
                    "samples": sum(len(t) for t in data["x"]),
                    "loss_per_epoch": fit(cfg.bc_dagger_epochs),
                    **validation(),
                }
            )
        out.update(dagger_rounds=rounds, samples=rounds[-1]["samples"])
        return {**out, **{k: v for k, v in rounds[-1].items() if k.startswith("validation")}}
    return {**out, **validation()}
