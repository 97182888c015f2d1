"""Rank trained checkpoints (of several runs or seeds) on held-out junction networks.

Choosing among runs by their numbers on the paper's networks is tuning on the
evaluation networks. This ranks them instead on networks drawn for the purpose, from a
seed that neither the runs' own checkpoint selection (``TrainConfig.transfer_seed``)
nor the policy report (:data:`experiments.policy_report.CHAINS_SEED`) uses:

* ``--chains`` junction chains (corridors in series) with ``--chain-agents`` aircraft;
* ``--merges`` merges (two or three streams onto one trunk) with each of the
  ``--merge-agents`` aircraft counts: converging traffic, where separation is lost.

Every network flies one metered episode of ``--episode-s`` seconds under the dynamics
the checkpoint was trained for, with the deterministic policy and no filter
(:func:`controllers.held_out.held_out_scores`). The score is the mean over all these
episodes of the selection score ``S + C - 10 I``
(:func:`layered_atm.metrics.selection_score`), as in a run's own checkpoint selection.

    python -m experiments.select_checkpoint runs/*/best.pt [--out ranking.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from controllers import load_policy
from controllers.held_out import held_out_scores
from controllers.train_config import TrainConfig
from experiments.trials import atomic_write_text, json_safe
from layered_atm.junction_chains import junction_chains, junction_merges
from layered_atm.validation import ConfigError

SELECTION_SEED = 30_000  # not TrainConfig.transfer_seed (20000), not CHAINS_SEED (2026)
KEYS = ("C", "S", "speed_kt", "I", "score")


def score_checkpoint(
    policy: str,
    chains: int = 24,
    merges: int = 24,
    chain_agents: int = 10,
    merge_agents: tuple[int, ...] = (20, 40),
    episode_s: float = 500.0,
    seed: int = SELECTION_SEED,
) -> dict[str, Any]:
    """Held-out score of one checkpoint (see the module docstring): means of C%, S%,
    speed (kt), I% and the score over all episodes, and per group of networks."""
    pol = load_policy(policy)
    if pol.train_config is None:
        raise ConfigError(f"policy {policy!r} carries no training config")
    cfg = dataclasses.replace(
        TrainConfig.from_dict(pol.train_config), transfer_episode_s=episode_s, transfer_seed=seed
    )
    groups = {
        f"chains_{chain_agents}": held_out_scores(
            pol.actor, cfg, junction_chains(chains, seed), chain_agents, pol.device
        )
    }
    merge_nets = junction_merges(merges, seed)
    for n in merge_agents:
        groups[f"merges_{n}"] = held_out_scores(pol.actor, cfg, merge_nets, n, pol.device)
    rows = [r for g in groups.values() for r in g]
    out: dict[str, Any] = {
        "policy": str(policy),
        "dynamics": pol.dynamics_profile,
        "episodes": len(rows),
    }
    out.update({k: float(np.mean([r[k] for r in rows])) for k in KEYS})
    out["groups"] = {
        g: {k: float(np.mean([r[k] for r in g_rows])) for k in KEYS} for g, g_rows in groups.items()
    }
    return out


def markdown(ranking: list[dict[str, Any]]) -> str:
    """The ranking as a markdown table, best first: score, then C / S / kt / I per group."""
    groups = list(ranking[0]["groups"])
    lines = [
        "| rank | checkpoint | score | " + " | ".join(groups) + " |",
        "|---" * (3 + len(groups)) + "|",
    ]
    for i, r in enumerate(ranking, 1):
        cells = [
            f"{g['C']:.1f} / {g['S']:.1f} / {g['speed_kt']:.1f} / {g['I']:.2f}"
            for g in r["groups"].values()
        ]
        lines.append(f"| {i} | `{r['policy']}` | {r['score']:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="checkpoint paths or shipped names")
    ap.add_argument("--chains", type=int, default=24)
    ap.add_argument("--merges", type=int, default=24)
    ap.add_argument("--chain-agents", type=int, default=10)
    ap.add_argument("--merge-agents", type=int, nargs="+", default=[20, 40])
    ap.add_argument("--episode-s", type=float, default=500.0, help="episode length (s)")
    ap.add_argument("--seed", type=int, default=SELECTION_SEED)
    ap.add_argument("--out", default=None, help="also write the ranking as JSON here")
    args = ap.parse_args(argv)
    try:
        counts = {
            "--chains": args.chains,
            "--merges": args.merges,
            "--chain-agents": args.chain_agents,
            "--merge-agents": min(args.merge_agents),
        }
        for flag, v in counts.items():
            if v < 1:
                raise ConfigError(f"{flag}={v} must be >= 1")
        if not args.episode_s > 0:
            raise ConfigError(f"--episode-s={args.episode_s} must be > 0")
        ranking = []
        for p in args.policies:
            ranking.append(
                score_checkpoint(
                    p,
                    args.chains,
                    args.merges,
                    args.chain_agents,
                    tuple(args.merge_agents),
                    args.episode_s,
                    args.seed,
                )
            )
            print(f"{p}: score {ranking[-1]['score']:.1f}", file=sys.stderr, flush=True)
    except ConfigError as exc:
        print(f"select_checkpoint: error: {exc}", file=sys.stderr)
        return 2
    ranking.sort(key=lambda r: -r["score"])
    print(markdown(ranking))
    if args.out:
        atomic_write_text(Path(args.out), json.dumps(json_safe(ranking), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
