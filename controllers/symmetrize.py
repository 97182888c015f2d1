"""Make a trained policy exactly equivariant to mirroring the world, with the same weights.

    python -m controllers.symmetrize SRC.pt DST.pt

``DST`` is ``SRC`` with ``model_config.reflection_symmetric = True``
(:class:`controllers.model.ModelConfig`): every decision averages the network's Beta
logits for the observation and, mirrored back, for its mirror image, so a left turn is
flown as the mirror image of the same right turn. The weights, the training config (the
run as it was trained) and the metrics are kept; ``metrics["symmetrized_from"]`` names
the source file. Written atomically (:func:`controllers.checkpoint.save_policy_checkpoint`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from controllers.model import Actor
from controllers.policy import MARLPolicy, load_policy
from layered_atm.validation import ConfigError


def symmetrize(src: str | Path, dst: str | Path) -> MARLPolicy:
    """Write the reflection-symmetric version of the policy ``src`` (a shipped name or a
    checkpoint path) to ``dst`` and return it."""
    pol = load_policy(src)
    mc = dataclasses.replace(pol.model_config, reflection_symmetric=True)
    actor = Actor(mc)
    actor.load_state_dict(pol.actor.state_dict(), strict=True)
    out = MARLPolicy(actor, mc, pol.train_config, {**pol.metrics, "symmetrized_from": str(src)})
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    out.save(dst)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m controllers.symmetrize", description=__doc__.splitlines()[0]
    )
    ap.add_argument("src", help="checkpoint path or shipped name")
    ap.add_argument("dst", help="output checkpoint path")
    args = ap.parse_args(argv)
    try:
        symmetrize(args.src, args.dst)
    except ConfigError as exc:
        print(f"symmetrize: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
