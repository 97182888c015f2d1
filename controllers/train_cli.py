"""``layered-atm train``: train the flow-shaping policy from a YAML config.

    layered-atm train --config configs/train_default.yaml --out runs/default [--resume] [--seed S]

The YAML file is a nested mapping of :class:`controllers.train_config.TrainConfig`
fields (``env: {dynamics: {profile: paper}}``; unknown keys, keys of the flat layout of
earlier versions, and values not of the field's type or out of range are an error,
reported on one line with the field's dotted path before anything is trained).
``--seed``, ``--total-steps`` and ``--device`` override the file. The output folder
receives ``progress.csv``, ``tb/`` (TensorBoard), ``best.pt`` (best validation score
after the curriculum reached its final weights), ``last.pt``, ``train_state.pt`` (for
``--resume``; tensors and plain data, read without running code from it, see
:mod:`controllers.train_state`) and ``train_config.json``. A ``train_state.pkl`` left
by an earlier version is never read: such a run is started anew with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from layered_atm.input_files import load_yaml, read_text
from layered_atm.validation import ConfigError

if TYPE_CHECKING:
    from controllers.train_config import TrainConfig


def load_train_config(path: str | Path, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Read a YAML training config into a validated ``TrainConfig``; ``overrides`` (top-level
    fields, None = not given) replace the file's."""
    from controllers.checkpoint import V1_TRAIN_CONFIG_PATHS
    from controllers.train_config import TrainConfig

    path = Path(path)
    data = load_yaml(read_text(path, "--config"), f"--config {str(path)!r}") or {}
    if not isinstance(data, dict):
        raise ConfigError(f"--config: {str(path)!r} must hold a mapping of TrainConfig fields")
    moved = [k for k in data if k in V1_TRAIN_CONFIG_PATHS]
    if moved:
        raise ConfigError(
            f"--config {str(path)!r}: {moved[0]!r} is now "
            f"{V1_TRAIN_CONFIG_PATHS[moved[0]]!r} (nested keys, as in "
            "configs/train_default.yaml)"
        )
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return TrainConfig.from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"--config {str(path)!r}: {exc}") from None


def _run(args: argparse.Namespace) -> int:
    from controllers.train import train
    from controllers.train_state import LEGACY_TRAIN_STATE_FILE, TRAIN_STATE_FILE

    cfg = load_train_config(
        args.config, {"seed": args.seed, "total_steps": args.total_steps, "device": args.device}
    )
    if args.no_progress:
        cfg = dataclasses.replace(cfg, progress_bar=False)
    out = Path(args.out)
    held = any((out / f).exists() for f in (TRAIN_STATE_FILE, LEGACY_TRAIN_STATE_FILE))
    if not args.resume and held and not args.overwrite:
        raise ConfigError(
            f"--out {str(out)!r} already holds a training run; pass --resume to "
            "continue it or --overwrite to start anew"
        )
    t0 = time.time()
    res = train(cfg, out, resume=args.resume)
    summary = {
        "out": str(out),
        "wall_s_this_call": round(time.time() - t0, 1),
        **{k: v for k, v in res.last_row.items() if v != ""},
    }
    print(json.dumps(summary, indent=2, default=float))
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``train`` with the ``layered-atm`` command line."""
    p = subparsers.add_parser(
        "train",
        help="train the graph-MAPPO flow-shaping policy",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", required=True, help="YAML file of TrainConfig fields (nested)")
    p.add_argument("--out", required=True, help="output folder (checkpoints, logs)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--seed", type=int, default=None, help="override the config's seed")
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help="override total environment steps (summed over parallel episodes)",
    )
    p.add_argument(
        "--device",
        choices=["auto", "cpu", "cuda"],
        default=None,
        help="torch device (default: the config's, 'auto' = cuda if available)",
    )
    p.add_argument("--overwrite", action="store_true", help="start anew even if --out holds a run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
    return p
