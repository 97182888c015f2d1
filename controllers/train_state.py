"""The training state of a run (``train_state.pt``), written and read without pickle.

Written atomically at every checkpoint, read by ``train(..., resume=True)``: a
``torch.save`` of plain data only, read back with ``torch.load(weights_only=True)``,
which builds tensors and Python containers and runs no code from the file. Entries
(:data:`TRAIN_STATE_ENTRIES`):

* ``format`` / ``format_version`` - :data:`TRAIN_STATE_FORMAT`,
  :data:`TRAIN_STATE_FORMAT_VERSION` (version 1, with the flat train config of earlier
  versions, is refused: such a run is started anew);
* ``update`` (updates done), ``best_score``, ``elapsed_s`` (s in the training loop);
* ``train_config`` - ``TrainConfig.to_dict()``;
* ``actor``, ``critic``, ``optim`` - state dicts;
* ``vnorm`` - the value normalizer's ``mean``, ``var``, ``count`` (floats);
* ``sim`` - the training environment's :meth:`~controllers.training_env.MixedSim.state_dict`
  (arrays as tensors, its generators' states as dicts of ints);
* ``rng`` - the torch, numpy and Python global generators' states (:func:`rng_state`);
* ``losses`` - the loss history; ``recent`` - the recent episodes' metrics (tensors).

A ``train_state.pkl`` (the pickle of earlier versions) is never read.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from controllers.checkpoint import load_plain, save_plain
from layered_atm.validation import ConfigError

TRAIN_STATE_FILE = "train_state.pt"
LEGACY_TRAIN_STATE_FILE = "train_state.pkl"  # earlier versions' pickle: refused, never read
TRAIN_STATE_FORMAT = "layered-atm-train-state"
TRAIN_STATE_FORMAT_VERSION = 2
TRAIN_STATE_ENTRIES = {
    "update": int,
    "best_score": float,
    "elapsed_s": float,
    "train_config": dict,
    "actor": dict,
    "critic": dict,
    "optim": dict,
    "vnorm": dict,
    "sim": dict,
    "rng": dict,
    "losses": list,
    "recent": dict,
}


def tensors(tree: Any) -> Any:  # noqa: ANN401
    """``tree`` (nested dicts and lists) with each numpy array as a tensor (dtype and
    values kept), so that ``torch.load(weights_only=True)`` reads it back."""
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree.copy())
    if isinstance(tree, dict):
        return {k: tensors(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [tensors(v) for v in tree]
    return tree


def arrays(tree: Any) -> Any:  # noqa: ANN401
    """Inverse of :func:`tensors`: each tensor in ``tree`` as a numpy array."""
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    if isinstance(tree, dict):
        return {k: arrays(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [arrays(v) for v in tree]
    return tree


def rng_state() -> dict[str, Any]:
    """The global random generators' states as plain data: torch's (a byte tensor),
    numpy's legacy one (a dict, its key as a tensor) and Python's (version, the 625 ints
    of its state, the cached Gaussian)."""
    version, internal, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": tensors(np.random.get_state(legacy=False)),
        "python": [version, list(internal), gauss],
    }


def set_rng_state(s: dict[str, Any]) -> None:
    """Restore :func:`rng_state`."""
    torch.set_rng_state(s["torch"])
    np.random.set_state(arrays(s["numpy"]))
    version, internal, gauss = s["python"]
    random.setstate((version, tuple(internal), gauss))


def write_train_state(out: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (the entries of the module docstring but the format tag) to
    ``out / TRAIN_STATE_FILE``, atomically."""
    save_plain(
        out / TRAIN_STATE_FILE,
        {"format": TRAIN_STATE_FORMAT, "format_version": TRAIN_STATE_FORMAT_VERSION, **state},
    )


def read_train_state(out: Path) -> dict[str, Any]:
    """The training state in ``out`` (:data:`TRAIN_STATE_FILE`), read without running code
    from it (``weights_only=True``); :class:`ConfigError` naming the file if it is
    missing, unreadable, not a training state of this version, or only the old pickle is
    there."""
    path = out / TRAIN_STATE_FILE
    if not path.exists():
        if (out / LEGACY_TRAIN_STATE_FILE).exists():
            raise ConfigError(
                f"--resume: {str(out / LEGACY_TRAIN_STATE_FILE)!r} is in the old "
                "pickle format, which is never loaded (a pickle can run code); the "
                "training state format changed: start the run anew with "
                "--overwrite"
            )
        raise ConfigError(f"--resume: no training state at {path}")
    st = load_plain(path, "--resume: training state", "training state")
    if (
        not isinstance(st, dict)
        or st.get("format") != TRAIN_STATE_FORMAT
        or st.get("format_version") != TRAIN_STATE_FORMAT_VERSION
    ):
        raise ConfigError(
            f"--resume: {str(path)!r} is not a training state of this version "
            f"(format {TRAIN_STATE_FORMAT!r} version {TRAIN_STATE_FORMAT_VERSION}); "
            "start the run anew with --overwrite"
        )
    for k, tp in TRAIN_STATE_ENTRIES.items():
        if not isinstance(st.get(k), tp):
            raise ConfigError(
                f"--resume: training state {str(path)!r} lacks {k!r} (a {tp.__name__})"
            )
    return st
