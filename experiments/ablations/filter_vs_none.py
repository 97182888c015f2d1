"""Ablation (headline): the same controller and seeds without and with the CBF-QP filter."""

from __future__ import annotations

import sys

from experiments.ablations.common import base_parser, compare, run_main


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser("filter_vs_none", __doc__, ("controller", "policy", "heterogeneous"))
    args = p.parse_args(argv)
    return compare(args, "none", {"filter": "none"}, "cbf", {"filter": "cbf"})


if __name__ == "__main__":
    sys.exit(run_main(run))
