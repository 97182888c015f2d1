"""Ablation (headline): the same controller and seeds without a filter, with the CBF-QP
filter and with BlueSky's modified voltage potential conflict resolution (the field's
classic baseline).

``--variants LABEL [LABEL ...]`` flies, after the headline arms, the CBF filter's variants
on the very trials of the ``cbf`` arm (the same specs, seeds and policy, the filter built
as the eval CLI builds it with the fields of the variant changed): ``B`` (a separation
barrier of :data:`safety.BARRIERS`), ``B+walls`` (with the airspace rows), either with
``+equal`` (equal input weights, 30 s look-ahead, gamma 0.3: the ``authors_code``
defaults but the fallback's, :data:`safety.cbf_filter.PROFILE_DEFAULTS`), with
``+condition`` or ``+safe_set`` (the fallback's ``evade_trigger``), ``+gamma1``
(``gamma=1``: the one-step safe set, where the two fallback triggers are one; the
``paper`` default in the nominal world) or ``+gamma06`` (``gamma=0.6``: the ``paper``
default in an off-nominal world), and with
``+bearing`` or ``+predictive`` (the fallback's ``evasion``); a field a label does not
name keeps the default of the run's dynamics profile (under ``paper``: the ``auto``
evasion, the ``safe_set`` trigger, so ``closest_approach+condition+bearing`` is the
filter of the ``authors_code`` fallback rules). It prints one
row per variant and aircraft count: mean C%, speed, I% exact, the filter's activity (> 1%
of an actuator range, and any change), and the least exact separation over the trials
with the number of trials below the 0.15 km standard (the ``none`` arm's row first).
``--flow`` releases the metered aircraft through that flow layer in every arm
(``layered-atm eval --flow``; default ``fixed``).
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

from experiments.ablations.common import base_config, base_parser, compare_arms, run_main
from layered_atm.config import SEPARATION_KM
from layered_atm.validation import ConfigError
from safety.barriers import BARRIERS, FIRST_ORDER

VARIANT_MEANS = (
    "conformance_pct",
    "avg_speed_kt",
    "intervention_exact_pct",
    "filter_intervention_pct",
    "filter_intervention_any_pct",
)


EQUAL = {"weight_omega": 1.0, "horizon_s": 30.0, "gamma": 0.3}


OPTIONS = (
    "walls",
    "equal",
    "condition",
    "safe_set",
    "gamma1",
    "gamma06",
    "bearing",
    "predictive",
)
"""The options a variant label may add to its barrier, in this order."""
_EXCLUSIVE = (
    {"equal", "gamma1"},
    {"equal", "gamma06"},
    {"gamma1", "gamma06"},
    {"condition", "safe_set"},
    {"bearing", "predictive"},
)


def variant_fields(label: str) -> dict:
    """The :class:`safety.CBFConfig` fields of a variant label
    (``B[+walls][+equal][+condition|+safe_set][+gamma1|+gamma06][+bearing|+predictive]``)."""
    barrier, *opts = label.split("+")
    ordered = [o for o in OPTIONS if o in opts]
    if barrier not in BARRIERS or opts != ordered or any(x <= set(opts) for x in _EXCLUSIVE):
        raise ConfigError(
            f"--variants {label!r}: expected "
            "B[+walls][+equal][+condition|+safe_set][+gamma1|+gamma06][+bearing|+predictive]"
            f" with B one of {list(BARRIERS)} (+equal, +gamma1 and +gamma06 each set gamma)"
        )
    out: dict = {"barrier": barrier, "corridor_walls": "walls" in opts}
    if "equal" in opts:
        out.update(EQUAL, slack_linear=None, slack_quadratic=None)
    for trigger in ("condition", "safe_set"):
        if trigger in opts:
            out["evade_trigger"] = trigger
    if barrier not in FIRST_ORDER:  # safe_set needs a barrier of relative degree 1
        out.setdefault("evade_trigger", "condition")
    for opt, gamma in (("gamma1", 1.0), ("gamma06", 0.6)):
        if opt in opts:
            out["gamma"] = gamma
    for evasion in ("bearing", "predictive"):
        if evasion in opts:
            out["evasion"] = evasion
    return out


def fly_variants(args, labels: list[str]) -> dict[str, dict[str, dict[str, float]]]:  # noqa: ANN001
    """Per label (``none`` first) and aircraft count, the statistics of the module
    docstring, on the ``cbf`` arm's trials."""
    from experiments.evaluate import plan_specs
    from experiments.trials import build_stack, env_config
    from layered_atm import Stack
    from layered_atm.metrics import episode_metrics
    from layered_atm.network import load_network
    from layered_atm.rollout import run_episodes
    from safety import CBFFilter

    fields = {label: variant_fields(label) for label in labels}
    specs, _ = plan_specs(replace(base_config(args), filter="cbf"))
    net = load_network(args.scenario)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for label in ["none", *labels]:
        out[label] = {}
        for n in sorted({s.agents for s in specs}):
            group = [s for s in specs if s.agents == n]
            configs = [env_config(s) for s in group]
            policy = build_stack(group[0], configs[0]).policy  # one proposal for the lockstep
            stacks = []
            for spec, cfg in zip(group, configs, strict=True):
                base = build_stack(spec, cfg)
                filt = None
                if label != "none":
                    filt = CBFFilter(replace(base.safety_filter.config, **fields[label]))
                stacks.append(Stack(policy, filt))
            rows = []
            for rec, flog in run_episodes(net, stacks, n, configs, seeds=[s.seed for s in group]):
                rows.append({**episode_metrics(rec), **flog.summary()})
            sep = np.array([r["min_separation_km"] for r in rows])
            out[label][str(n)] = {
                **{k: float(np.mean([r.get(k, 0.0) for r in rows])) for k in VARIANT_MEANS},
                "min_separation_km": float(sep.min()),
                "trials_below_separation": int((sep < SEPARATION_KM).sum()),
                "trials": len(rows),
            }
    return out


def variants_table(res: dict[str, dict[str, dict[str, float]]]) -> str:
    lines = [
        "| variant | N | C% | kt | I% exact | filter active % (> 1% / any) | min sep km "
        "| trials < 0.15 km |",
        "|---" * 8 + "|",
    ]
    for label, by_n in res.items():
        for n, m in by_n.items():
            lines.append(
                f"| {label} | {n} | {m['conformance_pct']:.2f} | {m['avg_speed_kt']:.1f} | "
                f"{m['intervention_exact_pct']:.3f} | {m['filter_intervention_pct']:.2f} / "
                f"{m['filter_intervention_any_pct']:.2f} | {m['min_separation_km']:.3f} | "
                f"{m['trials_below_separation']} of {m['trials']} |"
            )
    return "\n".join(lines)


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser("filter_vs_none", __doc__, ("controller", "policy", "heterogeneous", "flow"))
    p.add_argument(
        "--variants",
        nargs="*",
        default=[],
        metavar="LABEL",
        help=(
            "CBF variants to fly on the cbf arm's trials: "
            "B[+walls][+equal][+condition|+safe_set][+gamma1|+gamma06][+bearing|+predictive], "
            f"B of {list(BARRIERS)}"
        ),
    )
    p.add_argument(
        "--variants-only", action="store_true", help="fly only the variants (no headline arms)"
    )
    args = p.parse_args(argv)
    for label in args.variants:
        variant_fields(label)
    text = ""
    if not args.variants_only:
        text = compare_arms(args, {name: {"filter": name} for name in ("none", "cbf", "mvp")})
    if args.variants:
        text += "\n" + variants_table(fly_variants(args, args.variants)) + "\n"
    return text


if __name__ == "__main__":
    sys.exit(run_main(run))
