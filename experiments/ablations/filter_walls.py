"""Ablation: the CBF-QP filter without and with its corridor-wall barrier (same seeds)."""

from __future__ import annotations

import sys

from experiments.ablations.common import base_parser, compare, run_main


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser("filter_walls", __doc__, ("controller", "policy", "heterogeneous"))
    args = p.parse_args(argv)
    return compare(
        args,
        "cbf",
        {"filter": "cbf", "filter_walls": False},
        "cbf_walls",
        {"filter": "cbf", "filter_walls": True},
    )


if __name__ == "__main__":
    sys.exit(run_main(run))
