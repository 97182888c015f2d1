"""Policy checkpoint files: where the shipped ones are, how one is written and read.

A checkpoint (``torch.save`` of a plain dict, read with ``weights_only=True``) holds:

* ``format`` / ``format_version`` - :data:`CHECKPOINT_FORMAT`,
  :data:`CHECKPOINT_FORMAT_VERSION`;
* ``obs_spec_version`` - the :data:`layered_atm.observations.OBS_SPEC_VERSION` it was
  trained with (a mismatch is refused: the observation layout changed);
* ``model_config`` - :meth:`controllers.model.ModelConfig.to_dict`, every architectural
  choice (sizes, activation, action bounds), from which the trained network is rebuilt;
* ``train_config`` - the run's :meth:`controllers.train_config.TrainConfig.to_dict`
  (nested: ``env``, ``plain_single``, ``reward``, ``curriculum``, ``model`` groups);
* ``state_dict`` - the actor's weights;
* ``metrics`` - validation metrics and provenance.

Versions: 2 is written. 1 (the flat ``train_config`` of earlier versions) is read and
its ``train_config`` converted to the nested layout by :func:`nested_train_config`
(:data:`V1_TRAIN_CONFIG_PATHS`); nothing else changed between the two. Fields added to
the training world since a file was written read as what it trained with
(:func:`as_trained`).

Nothing in a checkpoint file is executed: ``torch.load(weights_only=True)`` builds only
tensors and plain containers, and refuses (a :class:`ConfigError` naming the file) a
pickle that would call anything else.

Shipped names (:data:`SHIPPED`): ``default`` is ``checkpoints/default.pt`` (``paper``
dynamics profile, fine-tuned in the off-nominal world), ``default_nominal`` the
nominal-world policy it was fine-tuned from, ``authors_code`` the one trained under that
profile.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from controllers.model import ModelConfig
from layered_atm.config import DYNAMICS_PROFILES, DynamicsConfig
from layered_atm.observations import OBS_SPEC_VERSION
from layered_atm.validation import ConfigError, require_choice

CHECKPOINT_FORMAT = "layered-atm-policy"
CHECKPOINT_FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
SHIPPED = {
    "default": "default.pt",
    "default_nominal": "default_nominal.pt",
    "authors_code": "authors_code.pt",
}

# version 1's flat train_config keys -> their dotted path in the nested layout (keys not
# listed keep their place)
V1_TRAIN_CONFIG_PATHS = {
    "dynamics_profile": "env.dynamics.profile",
    "episode_s": "env.episode_s",
    "separation_km": "env.separation_km",
    "max_neighbors": "env.max_neighbors",
    "sensing_radius_km": "env.sensing_radius_km",
    "single": "env.single",
    "separation_radius_km": "reward.separation_radius_km",
    "closing_gain": "reward.closing_gain",
    "reward_weights": "curriculum.final",
    "separation_window": "curriculum.separation_window",
    "separation_start_scale": "curriculum.separation_start_scale",
    "collision_window": "curriculum.collision_window",
    "collision_start_scale": "curriculum.collision_start_scale",
    # the trainer-side shaping of version 1, now two of the simulator's reward terms
    "time_penalty": "curriculum.final.time_penalty",
    "lateral_penalty": "curriculum.final.lateral",
    "lateral_cap": "reward.lateral_cap",
    **{
        k: f"model.{k}"
        for k in (
            "hidden",
            "embed",
            "attn_layers",
            "attn_heads",
            "activation",
            "speed_action",
            "envelope_margin",
            "reflection_symmetric",
        )
    },
}


def nested_train_config(flat: dict[str, Any]) -> dict[str, Any]:
    """A version-1 (flat) ``train_config`` in the nested layout: each key of
    :data:`V1_TRAIN_CONFIG_PATHS` moved to its path, mappings that meet at one path
    merged (``reward_weights`` and a weight of its own)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = V1_TRAIN_CONFIG_PATHS.get(key, key).split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        if isinstance(value, dict):  # a copy, merged with what is already there
            value = {**(node[leaf] if isinstance(node.get(leaf), dict) else {}), **value}
        node[leaf] = value
    return out


def as_trained(train_config: dict[str, Any]) -> dict[str, Any]:
    """A nested ``train_config`` with the fields added to the training world since it was
    written at the values it trained with: an off-nominal ``actuation`` without
    ``broadcast_intent`` predicted the neighbours in straight flight over the command
    delay (False)."""
    world = train_config.get("off_nominal")
    act = world.get("actuation") if isinstance(world, dict) else None
    if not isinstance(act, dict) or "broadcast_intent" in act:
        return train_config
    return {
        **train_config,
        "off_nominal": {**world, "actuation": {**act, "broadcast_intent": False}},
    }


def trained_dynamics_profile(train_config: dict[str, Any]) -> str:
    """The dynamics profile a nested ``train_config`` trained under
    (``env.dynamics.profile``; the :class:`DynamicsConfig` default where not given);
    :class:`ConfigError` if it is not a known profile."""
    node: Any = train_config
    for key in ("env", "dynamics"):
        node = node.get(key, {}) if isinstance(node, dict) else None
    profile = node.get("profile", DynamicsConfig().profile) if isinstance(node, dict) else node
    require_choice("env.dynamics.profile", profile, DYNAMICS_PROFILES)
    return profile


def save_policy_checkpoint(
    path: str | Path,
    actor: torch.nn.Module,
    model_config: ModelConfig,
    train_config: dict[str, Any],
    metrics: dict[str, Any] | None = None,
) -> None:
    """Write a policy checkpoint atomically: the actor's weights, ``model_config``, the
    run's nested ``train_config`` (``TrainConfig.to_dict()``) and ``metrics``."""
    ckpt = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "obs_spec_version": OBS_SPEC_VERSION,
        "model_config": model_config.to_dict(),
        "train_config": train_config,
        "state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()},
        "metrics": dict(metrics or {}),
    }
    path = Path(path)
    save_plain(path, ckpt)


def resolve_checkpoint(name_or_path: str | Path) -> Path:
    """Path of a shipped checkpoint name (``default``, ``authors_code``) or a file path."""
    key = str(name_or_path)
    if key in SHIPPED:
        path = CHECKPOINT_DIR / SHIPPED[key]
        if not path.exists():
            raise ConfigError(f"shipped policy {key!r} is not installed (missing {path})")
        return path
    path = Path(name_or_path)
    if not path.exists():
        raise ConfigError(
            f"policy checkpoint {str(path)!r} does not exist (shipped names: {sorted(SHIPPED)})"
        )
    if not path.is_file():
        raise ConfigError(f"policy checkpoint {str(path)!r} is not a file")
    return path


def save_plain(path: Path, data: dict[str, Any]) -> None:
    """``torch.save`` of plain data (tensors and Python containers) to ``path``, atomically
    (temporary file in the same folder, then :func:`os.replace`)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)


def load_plain(path: Path, label: str, kind: str) -> Any:  # noqa: ANN401 - the stored object
    """The object :func:`save_plain` stored, read with ``weights_only=True`` (builds
    tensors and plain containers only, runs no code from the file); ConfigError
    ``"<label> '<path>' is corrupt or not a <kind>"`` when it cannot be read."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ConfigError(
            f"{label} {str(path)!r} is corrupt or not a {kind} ({type(exc).__name__}: {first})"
        ) from None


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and check a checkpoint dict, its ``train_config`` in the nested layout;
    raise :class:`ConfigError` naming the file and the problem."""
    path = Path(path)
    ckpt = load_plain(path, "policy checkpoint", "checkpoint")
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(
            f"policy checkpoint {str(path)!r} is not a layered-atm policy file "
            f"(missing format tag {CHECKPOINT_FORMAT!r})"
        )
    if ckpt.get("format_version") not in READABLE_VERSIONS:
        raise ConfigError(
            f"policy checkpoint {str(path)!r} has format_version "
            f"{ckpt.get('format_version')!r}; this code reads "
            f"{list(READABLE_VERSIONS)}"
        )
    if ckpt.get("obs_spec_version") != OBS_SPEC_VERSION:
        raise ConfigError(
            f"policy checkpoint {str(path)!r} was trained with observation spec "
            f"version {ckpt.get('obs_spec_version')!r}, but the simulator produces "
            f"version {OBS_SPEC_VERSION}; retrain the policy"
        )
    for key in ("model_config", "train_config", "state_dict"):
        if not isinstance(ckpt.get(key), dict):
            raise ConfigError(f"policy checkpoint {str(path)!r} lacks {key!r} (a mapping)")
    if not isinstance(ckpt.get("metrics", {}), dict):
        raise ConfigError(f"policy checkpoint {str(path)!r}: 'metrics' must be a mapping")
    if ckpt["format_version"] == 1:
        ckpt["train_config"] = nested_train_config(ckpt["train_config"])
    ckpt["train_config"] = as_trained(ckpt["train_config"])
    return ckpt
