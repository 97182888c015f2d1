"""Ablation: a policy trained with the reward curriculum against one trained without.

Training is not done here (it takes hours): pass the two checkpoints, trained with the
same seed and budget by ``layered-atm train`` with and without the curriculum, as
``--with-curriculum PATH --without-curriculum PATH``. Without both files the ablation is
skipped (exit code 0 and a message), e.g. while the trainer cannot switch the curriculum off.
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments.ablations.common import base_parser, compare, run_main


def run(argv=None) -> str:  # noqa: ANN001
    p = base_parser("curriculum", __doc__, ("filter",), filter="none")
    p.add_argument("--with-curriculum", default=None, metavar="PATH")
    p.add_argument("--without-curriculum", default=None, metavar="PATH")
    args = p.parse_args(argv)
    paths = [args.with_curriculum, args.without_curriculum]
    if not all(x and Path(x).is_file() for x in paths):
        return ("skipped: the curriculum ablation needs two trained checkpoints "
                "(--with-curriculum PATH --without-curriculum PATH)")
    return compare(args, "curriculum", {"controller": "marl", "policy": args.with_curriculum},
                   "no_curriculum", {"controller": "marl", "policy": args.without_curriculum})


if __name__ == "__main__":
    sys.exit(run_main(run))
