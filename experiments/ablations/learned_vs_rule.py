"""Ablation: the learned MARL policy against the rule-based controller (matched seeds).

Needs the learned policy (``controllers/checkpoints/default.pt`` or ``--policy PATH``).
"""

from __future__ import annotations

import sys

from experiments.ablations.common import base_parser, compare, run_main


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser(
        "learned_vs_rule", __doc__, ("filter", "policy", "heterogeneous"), filter="none"
    )
    args = p.parse_args(argv)
    return compare(
        args, "rule", {"controller": "rule", "policy": None}, "marl", {"controller": "marl"}
    )


if __name__ == "__main__":
    sys.exit(run_main(run))
