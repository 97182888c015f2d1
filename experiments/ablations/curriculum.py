"""Ablation: a policy trained with the reward curriculum against one trained without.

Training is not done here (about 20 min per run): train the two with ``layered-atm
train`` from the same config, seed and budget, the second with the curriculum off (the
final weights from the start, :meth:`layered_atm.rewards.CurriculumSchedule.constant`)::

    curriculum:
      separation_window: [0.0, 0.0]
      separation_start_scale: 1.0
      collision_window: [0.0, 0.0]
      collision_start_scale: 1.0

and pass their checkpoints as ``--with-curriculum PATH --without-curriculum PATH``.
Without both files the ablation is skipped (exit code 0 and a message).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from experiments.ablations.common import base_parser, compare, run_main


def run(argv: Sequence[str] | None = None) -> str:
    """The comparison table of the two checkpoints, or why the ablation was skipped."""
    p = base_parser("curriculum", __doc__, ("filter",), filter="none")
    p.add_argument("--with-curriculum", default=None, metavar="PATH")
    p.add_argument("--without-curriculum", default=None, metavar="PATH")
    args = p.parse_args(argv)
    paths = [args.with_curriculum, args.without_curriculum]
    if not all(x and Path(x).is_file() for x in paths):
        return (
            "skipped: the curriculum ablation needs two trained checkpoints "
            "(--with-curriculum PATH --without-curriculum PATH)"
        )
    return compare(
        args,
        "curriculum",
        {"controller": "marl", "policy": args.with_curriculum},
        "no_curriculum",
        {"controller": "marl", "policy": args.without_curriculum},
    )


if __name__ == "__main__":
    sys.exit(run_main(run))
