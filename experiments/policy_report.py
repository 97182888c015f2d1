"""Scorecard of a learned policy against its targets, side by side with the rule-based
controller on the same seeds, without the safety filter.

* ``single`` with 5 aircraft on ``--seeds`` seeds, in two variants: ``plain`` (the
  paper's Table I ranges) and ``dense`` (the policy's own training randomization),
  with C% also per queue position (the lead aircraft's approach is the hard one);
* zero-shot on the paper's networks with ``--agents`` aircraft (default metered spawn,
  which is deterministic: one episode per size) and with 20 aircraft of which 4 are
  limited to 140 kt (``--het-seeds`` seeds);
* the free-flight bound: one aircraft alone on each route, flown by the rule-based
  controller (:mod:`experiments.free_flight`), and each controller's speed over it; both
  speeds are ``avg_speed_kt`` over the corridor traversal (first entry gate to goal,
  :mod:`layered_atm.metrics`), the same span;
* speed management before turns: on the dense single corridor with every aircraft
  spawning at 60 kt, the speed at the exit gate and the heading error on reaching the
  goal, by the turn from the corridor axis to the goal heading (the single corridor's
  stand-in for a junction; under ``paper`` a sharp one needs a slower exit);
* zero-shot on ``--chains`` held-out junction chains (:mod:`layered_atm.junction_chains`,
  seed ``CHAINS_SEED``, not the chains a run may select its checkpoint on) with 10
  metered aircraft each, and on ``--merges`` held-out merges (two or three streams onto
  one trunk, same seed) with 20 each: networks outside the repository's, as a check of
  transfer; the merges, unlike the chains, have converging traffic, so they show I%.

Every run uses the dynamics profile the policy was trained under.

    python -m experiments.policy_report [--policy default] [--out report.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from controllers import RuleBasedController, load_policy
from controllers.train_config import TrainConfig
from experiments.free_flight import free_flight
from experiments.trials import atomic_write_text, json_safe
from layered_atm.config import EnvConfig, SingleCorridorRandomization
from layered_atm.junction_chains import junction_chains, junction_merges
from layered_atm.metrics import episode_metrics
from layered_atm.network import load_network
from layered_atm.rollout import run_episode
from layered_atm.sim import BatchedCorridorSim
from layered_atm.stack import Stack
from layered_atm.units import MPS_TO_KT
from layered_atm.validation import ConfigError

NETWORKS = {"merge": 400.0, "double_merge": 400.0, "split_merge": 500.0, "combined": 500.0}
CHAINS_SEED = 2026  # differs from TrainConfig.transfer_seed (selection) on purpose
CHAIN_AGENTS, CHAIN_EPISODE_S = 10, 400.0
MERGE_AGENTS = 20
TURN_BINS_DEG = ((0, 20), (20, 45), (45, 70), (70, 105))


def exit_speed_by_turn(
    controller: Any, cfg: EnvConfig, episodes: int = 256, seed: int = 123
) -> list[dict[str, float]]:
    """Per bin of the coming turn (deg): mean exit-gate speed (kt), heading error on
    reaching the goal (deg) and share reaching it, on ``episodes`` dense single-corridor
    episodes of ``cfg`` with 5 aircraft, all spawning at 60 kt (batched, no autoreset)."""
    single = dataclasses.replace(cfg.single, initial_speed_kt_max=cfg.single.initial_speed_kt_min)
    cfg = dataclasses.replace(cfg, single=single)
    sim = BatchedCorridorSim(
        load_network("single"), 5, episodes, config=cfg, seed=seed, autoreset=False
    )
    obs = sim.reset(seed)
    axis, goal_dir = sim.c_axis[:, 0], sim.leg_goal_heading[:, 0, 0]
    turn = np.degrees(
        np.abs(
            np.arctan2(
                axis[:, 0] * goal_dir[:, 1] - axis[:, 1] * goal_dir[:, 0], (axis * goal_dir).sum(-1)
            )
        )
    )
    goal_heading = np.arctan2(goal_dir[:, 1], goal_dir[:, 0])[:, None]
    exit_kt = np.full((episodes, 5), np.nan)
    err_deg = np.full((episodes, 5), np.nan)
    for _ in range(cfg.num_steps):
        res = sim.step(controller.act(obs))
        obs = res.obs
        exit_kt = np.where(res.info["events"].exited, sim.state[..., 3] * MPS_TO_KT, exit_kt)
        err = np.degrees(np.abs(np.angle(np.exp(1j * (sim.state[..., 2] - goal_heading)))))
        err_deg = np.where(res.info["reached_goal"], err, err_deg)
        if not sim.active.any():
            break
    rows = []
    for lo, hi in TURN_BINS_DEG:
        sel = (turn >= lo) & (turn < hi)
        rows.append(
            {
                "turn_deg": [lo, hi],
                "episodes": int(sel.sum()),
                "exit_speed_kt": float(np.nanmean(exit_kt[sel])),
                "goal_heading_error_deg": float(np.nanmean(err_deg[sel])),
                "reached_pct": float(100.0 * np.mean(~np.isnan(err_deg[sel]))),
            }
        )
    return rows


METRICS = ("conformance_pct", "completion_pct", "avg_speed_kt", "intervention_pct")


def _mean_metrics(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.nanmean([r[k] for r in rows])) for k in (*METRICS, "min_separation_km")}


def _episodes(
    network: str, controller: Any, n: int, cfg: EnvConfig, seeds: range, by_position: bool = False
) -> dict:
    """Mean metrics over the seeds; with ``by_position`` also C% and S% per aircraft index
    (on the single corridor, the queue position, lead first)."""
    net = load_network(network)
    rows, conf, done = [], [], []
    for s in seeds:
        rec = run_episode(net, Stack(controller), n, cfg, seed=s)[0]
        rows.append(episode_metrics(rec))
        c = rec.counters()
        p2 = c["phase2_steps"]
        conf.append(np.where(p2 > 0, 100.0 * c["inside_steps"] / np.maximum(p2, 1), np.nan))
        done.append(100.0 * (rec.finish_step >= 0))
    out = _mean_metrics(rows)
    if by_position:
        out["conformance_by_queue_position_pct"] = np.nanmean(conf, axis=0).tolist()
        out["completion_by_queue_position_pct"] = np.mean(done, axis=0).tolist()
    return out


def report(
    policy_name: str = "default",
    seeds: int = 100,
    agents: tuple[int, ...] = (10, 20, 40),
    het_seeds: int = 2,
    chains: int = 16,
    merges: int = 16,
) -> dict[str, Any]:
    """All scorecard numbers as a JSON-safe dict (see the module docstring)."""
    pol = load_policy(policy_name)
    if pol.train_config is None:
        raise ConfigError(f"policy {policy_name!r} carries no training config")
    tc = TrainConfig.from_dict(pol.train_config)
    dyn = tc.env.dynamics
    ctrls = {"marl": pol, "rule": RuleBasedController(dyn)}
    out: dict[str, Any] = {
        "policy": policy_name,
        "dynamics": dyn.profile,
        "single": {},
        "networks": {},
        "free_flight_kt": {},
    }
    variants = {"plain": SingleCorridorRandomization(), "dense": tc.env.single}
    for variant, rnd in variants.items():
        cfg = EnvConfig(dynamics=dyn, episode_s=tc.env.episode_s, single=rnd)
        out["single"][variant] = {
            name: _episodes("single", c, tc.num_agents, cfg, range(seeds), by_position=True)
            for name, c in ctrls.items()
        }
    dense = EnvConfig(dynamics=dyn, episode_s=tc.env.episode_s, single=variants["dense"])
    out["exit_speed_by_turn"] = {name: exit_speed_by_turn(c, dense) for name, c in ctrls.items()}
    for net, episode_s in NETWORKS.items():
        ff = free_flight(load_network(net), dyn)
        out["free_flight_kt"][net] = float(np.mean([r["avg_speed_kt"] for r in ff]))
        cfg = EnvConfig(dynamics=dyn, episode_s=episode_s)
        table: dict[str, dict] = {}
        for n in agents:
            table[str(n)] = {name: _episodes(net, c, n, cfg, range(1)) for name, c in ctrls.items()}
        het = cfg.with_updates(num_slow=4)
        table["20_het4"] = {
            name: _episodes(net, c, 20, het, range(het_seeds)) for name, c in ctrls.items()
        }
        out["networks"][net] = table
    chain_cfg = EnvConfig(dynamics=dyn, episode_s=CHAIN_EPISODE_S)
    held_out = {
        "junction_chains": (junction_chains(chains, CHAINS_SEED), CHAIN_AGENTS),
        "junction_merges": (junction_merges(merges, CHAINS_SEED), MERGE_AGENTS),
    }
    for key, (nets, n_agents) in held_out.items():
        out[key] = {"count": len(nets), "seed": CHAINS_SEED}
        for name, c in ctrls.items():
            rows = [
                episode_metrics(run_episode(net, Stack(c), n_agents, chain_cfg, seed=0)[0])
                for net in nets
            ]
            out[key][name] = _mean_metrics(rows)
    return json_safe(out)


def _cell(m: dict[str, float], ff: float | None = None) -> str:
    s = (
        f"{m['conformance_pct']:.1f} / {m['completion_pct']:.1f} / {m['avg_speed_kt']:.1f} / "
        f"{m['intervention_pct']:.2f}"
    )
    return s + (f" ({100 * m['avg_speed_kt'] / ff:.0f}%)" if ff else "")


def markdown(rep: dict[str, Any]) -> str:
    """The scorecard as markdown tables: C% / S% / speed kt / I% per cell."""
    lines = [
        f"Policy `{rep['policy']}`, dynamics `{rep['dynamics']}`, no safety filter. "
        "Cells: C% / S% / speed kt / I% (speed as % of the free-flight bound); speed "
        "and I% over the corridor traversal (first entry gate to goal).",
        "",
        "| single, 5 aircraft | MARL | rule |",
        "|---|---|---|",
    ]
    for variant, r in rep["single"].items():
        lines.append(f"| {variant} | {_cell(r['marl'])} | {_cell(r['rule'])} |")
    for variant, r in rep["single"].items():
        for key, name in (
            ("conformance_by_queue_position_pct", "C%"),
            ("completion_by_queue_position_pct", "S%"),
        ):
            if key in r["marl"]:
                pos = {k: " / ".join(f"{v:.1f}" for v in r[k][key]) for k in ("marl", "rule")}
                lines.append(
                    f"| {variant}: {name} by queue position, lead first | "
                    f"{pos['marl']} | {pos['rule']} |"
                )
    if "exit_speed_by_turn" in rep:
        lines += [
            "",
            "| dense single, 60 kt spawns: coming turn | MARL exit kt / heading error "
            "at goal | rule exit kt / heading error at goal |",
            "|---|---|---|",
        ]
        for m, r in zip(rep["exit_speed_by_turn"]["marl"], rep["exit_speed_by_turn"]["rule"]):
            lo, hi = m["turn_deg"]
            lines.append(
                f"| {lo}-{hi} deg | {m['exit_speed_kt']:.1f} / "
                f"{m['goal_heading_error_deg']:.1f} deg | {r['exit_speed_kt']:.1f} / "
                f"{r['goal_heading_error_deg']:.1f} deg |"
            )
    lines += ["", "| network | N | MARL | rule |", "|---|---|---|---|"]
    for net, table in rep["networks"].items():
        ff = rep["free_flight_kt"][net]
        for n, r in table.items():
            lines.append(
                f"| {net} (free flight {ff:.1f} kt) | {n} | {_cell(r['marl'], ff)} | "
                f"{_cell(r['rule'], ff)} |"
            )
    ch = rep.get("junction_chains")
    if ch:
        lines.append(
            f"| {ch['count']} held-out junction chains (seed {ch['seed']}) | "
            f"{CHAIN_AGENTS} | {_cell(ch['marl'])} | {_cell(ch['rule'])} |"
        )
    mg = rep.get("junction_merges")
    if mg:
        lines.append(
            f"| {mg['count']} held-out merges (seed {mg['seed']}) | "
            f"{MERGE_AGENTS} | {_cell(mg['marl'])} | {_cell(mg['rule'])} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="default", help="shipped name or checkpoint path")
    ap.add_argument("--seeds", type=int, default=100, help="single-corridor seeds (default 100)")
    ap.add_argument("--agents", type=int, nargs="+", default=[10, 20, 40])
    ap.add_argument("--het-seeds", type=int, default=2)
    ap.add_argument("--chains", type=int, default=16, help="held-out junction chains")
    ap.add_argument("--merges", type=int, default=16, help="held-out merges")
    ap.add_argument("--out", default=None, help="also write the numbers as JSON here")
    args = ap.parse_args(argv)
    try:
        if (
            args.seeds < 1
            or args.het_seeds < 1
            or min(args.agents) < 1
            or args.chains < 1
            or args.merges < 1
        ):
            raise ConfigError("--seeds, --het-seeds, --agents, --chains and --merges must be >= 1")
        t0 = time.perf_counter()
        rep = report(
            args.policy, args.seeds, tuple(args.agents), args.het_seeds, args.chains, args.merges
        )
        rep["wall_s"] = time.perf_counter() - t0
    except ConfigError as exc:
        print(f"policy_report: error: {exc}", file=sys.stderr)
        return 2
    print(markdown(rep))
    if args.out:
        atomic_write_text(Path(args.out), json.dumps(rep, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
