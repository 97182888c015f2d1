"""Ablation (headline): the same controller and seeds without a filter, with the CBF-QP
filter and with BlueSky's modified voltage potential conflict resolution (the field's
classic baseline)."""

from __future__ import annotations

import sys

from experiments.ablations.common import base_parser, compare_arms, run_main


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser("filter_vs_none", __doc__, ("controller", "policy", "heterogeneous"))
    args = p.parse_args(argv)
    return compare_arms(args, {name: {"filter": name} for name in ("none", "cbf", "mvp")})


if __name__ == "__main__":
    sys.exit(run_main(run))
