"""Ablation: the learned MARL policy against the rule-based controller (matched seeds).

Needs the learned policy (``controllers/checkpoints/default.pt`` or ``--policy PATH``).
"""

from __future__ import annotations

import sys

from experiments.ablations.common import base_parser, compare, run_main


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser("learned_vs_rule", __doc__)
    p.add_argument("--filter", choices=("cbf", "none"), default="none")
    p.add_argument("--policy", default=None)
    p.add_argument("--heterogeneous", default=None)
    args = p.parse_args(argv)
    return compare(args, "rule", {"controller": "rule", "policy": None, "filter": args.filter},
                   "marl", {"controller": "marl", "filter": args.filter})


if __name__ == "__main__":
    sys.exit(run_main(run))
