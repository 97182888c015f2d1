"""Training throughput: prints agent-steps per second of the PPO loop.

One update of :mod:`controllers.train` is a rollout (``rollout_steps`` x ``num_envs``
episodes x ``num_agents`` aircraft, actions sampled from the actor, the critic's values)
followed by the advantages and the PPO epochs. This benchmark builds the trainer of a
training config (default ``configs/train_default.yaml``: 256 episodes x 5 aircraft x 32
steps = 40,960 agent-steps per update), flies a few rollouts to fill the episodes, then
times ``--updates`` updates for each count of torch threads in the PPO epochs
(``update_threads``), and prints per setting the median milliseconds of the rollout and
of the update and the agent-steps per second of the two together. Validation,
checkpoints and logs are not included (in a training run they add a tenth to a fifth).

Target (city-scale issue): >= 100,000 agent-steps/s on 2 cores.

    python benchmarks/bench_training.py [--config configs/train_default.yaml] [--updates 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

import controllers.train as trainer
from controllers.threads import torch_threads
from controllers.train_cli import load_train_config

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "train_default.yaml"))
    p.add_argument("--updates", type=int, default=5, help="timed updates per setting")
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="update_threads")
    args = p.parse_args()
    cfg = load_train_config(Path(args.config))
    trainer.set_threads(cfg.torch_threads, cfg.sim_threads)
    device = torch.device("cpu")
    torch.manual_seed(cfg.seed)
    learner = trainer.Learner.create(cfg.model_config, cfg.lr, device)
    sim = trainer.MixedSim(cfg)
    buf = trainer.Rollout.allocate(cfg, device)
    recent = trainer.RunState().recent
    for _ in range(3):  # the episodes fill up, the kernels compile
        trainer.collect_rollout(sim, learner, buf, cfg, device, None, recent)
    steps = cfg.rollout_steps * cfg.num_envs * cfg.num_agents
    print(
        f"config {Path(args.config).name}: {cfg.num_envs} episodes x {cfg.num_agents} "
        f"aircraft x {cfg.rollout_steps} steps = {steps:,} agent-steps per update, "
        f"{cfg.update_epochs} epochs x {cfg.num_minibatches} minibatches"
    )
    for threads in args.threads:
        run = dataclasses.replace(cfg, update_threads=threads)
        rollout_s, update_s = [], []
        for _ in range(args.updates):
            t0 = time.perf_counter()
            _, next_val = trainer.collect_rollout(sim, learner, buf, run, device, None, recent)
            t1 = time.perf_counter()
            _, adv, ret = trainer.advantages(buf, next_val, run, learner.vnorm)
            with torch_threads(threads):
                trainer.ppo_update(learner, buf, adv, ret, run, device, critic_only=False)
            rollout_s.append(t1 - t0)
            update_s.append(time.perf_counter() - t1)
        r, u = float(np.median(rollout_s)), float(np.median(update_s))
        print(
            f"update_threads={threads} rollout_ms={r * 1e3:.0f} update_ms={u * 1e3:.0f} "
            f"agent_steps_per_s={steps / (r + u):,.0f}"
        )


if __name__ == "__main__":
    main()
