"""Ablation: homogeneous traffic against K (or a fraction) of aircraft limited to 140 kt."""

from __future__ import annotations

import sys

from experiments.ablations.common import base_parser, compare, run_main


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser("homogeneous_vs_heterogeneous", __doc__)
    p.add_argument("--controller", choices=("marl", "rule"), default=None)
    p.add_argument("--policy", default=None)
    p.add_argument("--filter", choices=("cbf", "none"), default="none")
    p.add_argument("--slow", default="0.3", help="K or fraction of slow aircraft (default 0.3)")
    args = p.parse_args(argv)
    return compare(args, "hom", {"heterogeneous": None, "filter": args.filter},
                   "het", {"heterogeneous": args.slow, "filter": args.filter})


if __name__ == "__main__":
    sys.exit(run_main(run))
