"""Ablation: safety-filter settings on held-out merges (networks not in the repository).

The paper's networks are few, and every trial of the learned policy on them with
homogeneous metered traffic is the same episode. This flies the same controller on
``--merges`` randomly drawn merges per seed (:func:`layered_atm.junction_merges`; two or
three streams onto one trunk, where separation is lost; ``--networks chains``: as many
junction chains, :func:`layered_atm.junction_chains`, one route of corridors joined by
turns, where conformance is lost) with each of ``--agents`` aircraft counts, once per
filter setting:

* ``none`` - no filter;
* ``cbf`` - the CBF-QP filter as the eval CLI builds it;
* ``mvp`` - BlueSky's modified voltage potential conflict resolution (:mod:`safety.mvp`);
* ``cbf+walls`` - with its corridor-wall barrier (``--filter-walls``; the airspace rows,
  second to separation, :class:`safety.CBFConfig`);
* ``cbf+bearing`` - with the bearing evasion where the QP is infeasible
  (``CBFConfig(evasion="bearing")``, :mod:`safety.cbf_filter`; the default is ``auto``);
* ``cbf+condition`` - the evasion wherever the QP's command violates a pair's barrier
  condition (``CBFConfig(evade_trigger="condition")``; the default is ``safe_set``);
* ``cbf+bearing+condition`` - both (the ``authors_code`` profile's fallback rules);
* ``cbf+gamma06`` - ``CBFConfig(gamma=0.6)``, the decay rate the ``paper`` defaults
  keep in an off-nominal world (in the nominal one: 1, the one-step safe set);
* ``cbf@B`` and ``cbf+walls@B`` - the same with the separation barrier ``B`` (each of
  ``--barrier``, :data:`safety.BARRIERS`) instead of the default.

``--settings`` flies only the settings named (all of the above by default); a label
``cbf`` followed by any of the options ``+walls``, ``+bearing`` or ``+predictive``,
``+condition`` or ``+safe_set``, ``+gamma1`` or ``+gamma06`` (and ``@B``) names the
filter with each of those fields set (:data:`OPTIONS`), e.g. ``cbf+walls+gamma06``.

Per setting and aircraft count: mean C%, S%, speed (kt), I% (sampled and exact), the
filter's activity and infeasible QPs per episode, the minimum separation over all
episodes and the number of episodes whose minimum separation is below the 0.15 km
standard.

Metered entry with the simulator's spawn look-ahead (``--spawn-lookahead-s``, default
:data:`layered_atm.config.SPAWN_LOOKAHEAD_S`; 0: the distance check alone).

    python -m experiments.ablations.filter_held_out [--policy default] [--out F.json]
        [--barrier closest_approach hocbf_distance] [--settings none cbf cbf+walls]
        [--spawn-lookahead-s S]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from experiments.trials import atomic_write_text, json_safe
from layered_atm.config import SEPARATION_KM, SPAWN_LOOKAHEAD_S
from layered_atm.validation import ConfigError
from safety.barriers import BARRIERS

HELD_OUT_SEEDS = (2026, 2027, 2028)
NETWORKS = ("merges", "chains")
MERGE_EPISODE_S = 600.0  # the merges' episode length unless --episode-s says otherwise
MEANS = (
    "conformance_pct",
    "completion_pct",
    "avg_speed_kt",
    "intervention_pct",
    "intervention_exact_pct",
    "filter_intervention_pct",
    "filter_intervention_any_pct",
    "filter_infeasible_count",
)


OPTIONS: dict[str, dict[str, Any]] = {
    "walls": {"corridor_walls": True},
    "bearing": {"evasion": "bearing"},
    "predictive": {"evasion": "predictive"},
    "condition": {"evade_trigger": "condition"},
    "safe_set": {"evade_trigger": "safe_set"},
    "gamma1": {"gamma": 1.0},
    "gamma06": {"gamma": 0.6},
}
"""The CBF fields each option of a setting label sets."""


def setting(label: str) -> tuple[str, dict[str, Any]] | None:
    """The filter of a setting label: ``none``, ``mvp`` or ``cbf[+OPTION ...][@B]``
    (options of :data:`OPTIONS`, at most one setting each field; ``B`` of
    :data:`safety.BARRIERS`)."""
    if label == "none":
        return None
    if label == "mvp":
        return ("mvp", {})
    unknown = ConfigError(
        f"--settings {label!r} is not known; choose 'none', 'mvp' or "
        f"cbf[+OPTION ...][@B] with options of {list(OPTIONS)} (one per field) "
        f"and B of {list(BARRIERS)}"
    )
    head, _, barrier = label.partition("@")
    kind, *opts = head.split("+")
    if kind != "cbf" or (barrier and barrier not in BARRIERS):
        raise unknown
    fields: dict[str, Any] = {}
    for opt in opts:
        extra = OPTIONS.get(opt)
        if extra is None or set(extra) & set(fields):
            raise unknown
        fields.update(extra)
    if barrier:
        fields["barrier"] = barrier
    return ("cbf", fields)


DEFAULT_SETTINGS = (
    "none",
    "cbf",
    "mvp",
    "cbf+walls",
    "cbf+bearing",
    "cbf+condition",
    "cbf+bearing+condition",
    "cbf+gamma06",
)
"""The settings flown without ``--settings`` (with ``cbf@B`` and ``cbf+walls@B`` for each
``--barrier`` B)."""


def settings(barriers: tuple[str, ...] = ()) -> dict[str, tuple[str, dict[str, Any]] | None]:
    """Filter settings by label: ``None`` = no filter, else the filter (``cbf``: a
    :class:`safety.CBFConfig`, ``mvp``: a :class:`safety.MVPConfig`) and its config fields."""
    labels = [*DEFAULT_SETTINGS, *(f"{s}@{b}" for b in barriers for s in ("cbf", "cbf+walls"))]
    return {label: setting(label) for label in labels}


def compare_filters(
    policy: str = "default",
    merges: int = 16,
    seeds: tuple[int, ...] = HELD_OUT_SEEDS,
    agents: tuple[int, ...] = (20, 40),
    episode_s: float | None = None,
    barriers: tuple[str, ...] = (),
    only: tuple[str, ...] = (),
    spawn_lookahead_s: float = SPAWN_LOOKAHEAD_S,
    networks: str = "merges",
) -> dict[str, Any]:
    """Every filter setting on the same held-out merges, or ``networks="chains"`` junction
    chains (see the module docstring); ``episode_s`` None: :data:`MERGE_EPISODE_S` for
    merges, for chains the eval harness's length for the aircraft count
    (:func:`experiments.evaluate.default_episode_s`: every aircraft released and flown)."""
    from controllers import load_policy
    from experiments.evaluate import default_episode_s
    from layered_atm import Stack
    from layered_atm.config import DynamicsConfig, EnvConfig
    from layered_atm.junction_chains import junction_chains, junction_merges
    from layered_atm.metrics import episode_metrics
    from layered_atm.rollout import run_episode
    from safety import CBFConfig, CBFFilter, MVPConfig, MVPFilter

    for name, v in (("merges", merges), ("agents", min(agents, default=0))):
        if v < 1:
            raise ConfigError(f"--{name}={v} must be >= 1")
    if not seeds:
        raise ConfigError("--seeds needs at least one seed")
    if episode_s is not None and not episode_s > 0:
        raise ConfigError(f"--episode-s={episode_s} must be > 0")
    if networks not in NETWORKS:
        raise ConfigError(f"--networks {networks!r} is not known; choose from {list(NETWORKS)}")
    if not spawn_lookahead_s >= 0:
        raise ConfigError(f"--spawn-lookahead-s={spawn_lookahead_s} must be >= 0")
    for b in barriers:
        if b not in BARRIERS:
            raise ConfigError(f"--barrier {b!r} is not known; choose from {list(BARRIERS)}")
    chosen = settings(tuple(barriers))
    if only:
        chosen = {label: setting(label) for label in only}
    pol = load_policy(policy)
    profile = pol.dynamics_profile or "paper"
    dyn = DynamicsConfig.from_profile(profile)
    env = EnvConfig(dynamics=dyn, spawn_lookahead_s=spawn_lookahead_s)

    if episode_s is None and networks == "merges":
        episode_s = MERGE_EPISODE_S

    def env_for(net: Any, n: int) -> EnvConfig:  # None (chains): the harness's length
        if episode_s is not None:
            return env.with_updates(episode_s=episode_s)
        return env.with_updates(episode_s=default_episode_s(net, n, env))

    draw = junction_merges if networks == "merges" else junction_chains
    nets = [(seed, net) for seed in seeds for net in draw(merges, seed)]
    results: dict[str, dict[str, Any]] = {}
    kinds = {"cbf": (CBFFilter, CBFConfig), "mvp": (MVPFilter, MVPConfig)}
    for label, flt in chosen.items():
        results[label] = {}
        for n in agents:
            rows = []
            for seed, net in nets:
                filt = None
                if flt is not None:
                    kind, fields = flt
                    make, conf = kinds[kind]
                    filt = make(conf(dynamics=dyn, **fields))
                rec, flog = run_episode(net, Stack(pol, filt), n, env_for(net, n), seed=seed)
                rows.append({**episode_metrics(rec), **(flog.summary() if filt else {})})
            sep = np.array([r["min_separation_km"] for r in rows])
            results[label][str(n)] = {
                **{k: float(np.mean([r.get(k, 0.0) for r in rows])) for k in MEANS},
                "min_separation_km": float(sep.min()),
                "episodes_below_separation": int((sep < SEPARATION_KM).sum()),
                "episodes": len(rows),
            }
    return {
        "policy": str(policy),
        "dynamics": profile,
        "networks": networks,
        "merges_per_seed": merges,
        "seeds": list(seeds),
        "episode_s": episode_s,
        "spawn_lookahead_s": spawn_lookahead_s,
        "barrier_default": CBFConfig(dynamics=dyn).barrier,
        "results": results,
    }


def markdown(res: dict[str, Any]) -> str:
    """One row per (setting, aircraft count)."""
    lines = [
        "| filter | N | C% | S% | kt | I% | I% exact | min sep km | episodes < 0.15 km "
        "| filter active % (> 1% / any) | infeasible QPs / episode |",
        "|---" * 11 + "|",
    ]
    for label, by_n in res["results"].items():
        for n, m in by_n.items():
            lines.append(
                f"| {label} | {n} | {m['conformance_pct']:.2f} | {m['completion_pct']:.1f} | "
                f"{m['avg_speed_kt']:.1f} | {m['intervention_pct']:.3f} | "
                f"{m['intervention_exact_pct']:.3f} | {m['min_separation_km']:.3f} | "
                f"{m['episodes_below_separation']} of {m['episodes']} | "
                f"{m['filter_intervention_pct']:.1f} / {m['filter_intervention_any_pct']:.1f} | "
                f"{m['filter_infeasible_count']:.1f} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.ablations.filter_held_out", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--policy", default="default", help="shipped name or checkpoint path")
    ap.add_argument(
        "--merges", type=int, default=16, help="networks (merges or chains) per seed (default 16)"
    )
    ap.add_argument(
        "--networks",
        choices=NETWORKS,
        default="merges",
        help="held-out junction merges (default) or junction chains",
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=list(HELD_OUT_SEEDS))
    ap.add_argument("--agents", type=int, nargs="+", default=[20, 40])
    ap.add_argument(
        "--episode-s",
        type=float,
        default=None,
        help=f"episode length (default: {MERGE_EPISODE_S:g} s for merges; for chains the eval "
        "harness's length for the aircraft count)",
    )
    ap.add_argument(
        "--barrier",
        nargs="*",
        default=[],
        metavar="B",
        help=f"separation barriers to fly besides the default (of {list(BARRIERS)})",
    )
    ap.add_argument(
        "--settings",
        nargs="*",
        default=[],
        metavar="LABEL",
        help="fly only these settings (default: all)",
    )
    ap.add_argument(
        "--spawn-lookahead-s",
        type=float,
        default=SPAWN_LOOKAHEAD_S,
        metavar="S",
        help=f"metered entry's look-ahead (default {SPAWN_LOOKAHEAD_S:g}; 0: distance check alone)",
    )
    ap.add_argument("--out", default=None, help="also write the results as JSON here")
    args = ap.parse_args(argv)
    try:
        res = compare_filters(
            args.policy,
            args.merges,
            tuple(args.seeds),
            tuple(args.agents),
            args.episode_s,
            tuple(args.barrier),
            tuple(args.settings),
            args.spawn_lookahead_s,
            args.networks,
        )
    except ConfigError as exc:
        print(f"filter_held_out: error: {exc}", file=sys.stderr)
        return 2
    print(markdown(res))
    if args.out:
        atomic_write_text(Path(args.out), json.dumps(json_safe(res), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
