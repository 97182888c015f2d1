"""Ablation: homogeneous traffic against K (or a fraction) of aircraft limited to 140 kt."""

from __future__ import annotations

import sys

from experiments.ablations.common import base_parser, compare, run_main
from experiments.eval_config import parse_heterogeneous


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser(
        "homogeneous_vs_heterogeneous", __doc__, ("controller", "policy", "filter"), filter="none"
    )
    p.add_argument("--slow", default="0.3", help="K or fraction of slow aircraft (default 0.3)")
    args = p.parse_args(argv)
    return compare(
        args,
        "hom",
        {"heterogeneous": 0.0},
        "het",
        {"heterogeneous": parse_heterogeneous(args.slow)},
    )


if __name__ == "__main__":
    sys.exit(run_main(run))
