"""The learned flow-shaping policy at execution time, and its checkpoint files.

A checkpoint (``torch.save`` of a plain dict, loaded with ``weights_only=True``) holds:

* ``format`` / ``format_version`` - file identification;
* ``obs_spec_version`` - the :data:`layered_atm.observations.OBS_SPEC_VERSION` it was
  trained with (a mismatch is refused: the observation layout changed);
* ``model_config`` - every architectural choice (sizes, activation, action bounds), from
  which :func:`load_policy` rebuilds exactly the trained network (type- and
  range-checked first, :meth:`controllers.mappo.ModelConfig.validate`: a wrong type or
  an absurd size is refused before anything is allocated);
* ``train_config`` - the full :class:`controllers.mappo.TrainConfig` of the run;
* ``state_dict`` - the actor's weights (must match the rebuilt network key by key and
  shape by shape, ``strict=True``);
* ``metrics`` - validation metrics and provenance.

Nothing in a checkpoint file is executed: ``torch.load(weights_only=True)`` builds only
tensors and plain containers, and refuses (a :class:`ConfigError` naming the file) a
pickle that would call anything else.

``load_policy("default")`` loads ``controllers/checkpoints/default.pt`` (trained under
the ``paper`` dynamics profile); ``load_policy("authors_code")`` the one trained under
that profile if shipped; any other argument is a file path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from controllers.mappo import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_FORMAT_VERSION,
    Actor,
    ModelConfig,
    TrainConfig,
    save_policy_checkpoint,
)
from layered_atm.observations import OBS_SPEC_VERSION, Observation
from layered_atm.validation import ConfigError

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
SHIPPED = {"default": "default.pt", "authors_code": "authors_code.pt"}


class MARLPolicy:
    """Shared-parameter actor executed per aircraft (decentralized, actor only).

    :meth:`act` maps an :class:`~layered_atm.Observation` of ``E`` episodes x ``N``
    aircraft to commands ``(E, N, 2)`` float64: turn rate (rad/s), acceleration
    (m/s^2), within the actuator bounds of the dynamics profile it was trained for;
    zero for inactive aircraft. Deterministic (the Beta mean) unless
    ``deterministic=False``.
    """

    def __init__(self, actor: Actor, model_config: ModelConfig,
                 train_config: TrainConfig | None = None, metrics: dict[str, Any] | None = None,
                 deterministic: bool = True, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.actor = actor.to(self.device).eval()
        self.model_config = model_config
        self.train_config = train_config
        self.metrics = metrics or {}
        self.deterministic = deterministic

    @property
    def dynamics_profile(self) -> str | None:
        """Dynamics profile the policy was trained under (``paper`` / ``authors_code``)."""
        return self.train_config.dynamics_profile if self.train_config else None

    @property
    def action_low(self) -> np.ndarray:
        return np.asarray(self.model_config.action_low, dtype=np.float64)

    @property
    def action_high(self) -> np.ndarray:
        return np.asarray(self.model_config.action_high, dtype=np.float64)

    @torch.no_grad()
    def act(self, obs: Observation, deterministic: bool | None = None) -> np.ndarray:
        """Commands ``(E, N, 2)`` (rad/s, m/s^2) for the observation."""
        det = self.deterministic if deterministic is None else deterministic
        vec = torch.as_tensor(np.asarray(obs.vector, dtype=np.float32), device=self.device)
        nb = torch.as_tensor(np.asarray(obs.neighbors, dtype=np.float32), device=self.device)
        mask = torch.as_tensor(np.asarray(obs.neighbor_mask, dtype=bool), device=self.device)
        shape = vec.shape[:-1]
        v = vec.reshape(-1, vec.shape[-1])
        n, m = nb.reshape(-1, *nb.shape[-2:]), mask.reshape(-1, mask.shape[-1])
        env_v = torch.as_tensor(np.asarray(obs.turn_envelope_mps, dtype=np.float32),
                                device=self.device).reshape(-1)
        if det:
            cmd = self.actor.deterministic(v, n, m, env_v)
        else:
            d = self.actor.dist(v, n, m)
            cmd = self.actor.to_command(d.sample(), v, env_v)
        cmd = cmd.reshape(*shape, 2).cpu().numpy().astype(np.float64)
        cmd = np.clip(cmd, self.action_low, self.action_high)
        return np.where(np.asarray(obs.active)[..., None], cmd, 0.0)

    def save(self, path: str | Path) -> None:
        """Write this policy as a checkpoint file (see module docstring)."""
        save_policy_checkpoint(path, self.actor, self.model_config,
                               self.train_config or TrainConfig(), self.metrics)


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
        raise ConfigError(f"policy checkpoint {str(path)!r} does not exist "
                          f"(shipped names: {sorted(SHIPPED)})")
    if not path.is_file():
        raise ConfigError(f"policy checkpoint {str(path)!r} is not a file")
    return path


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and check a checkpoint dict; raise :class:`ConfigError` naming the problem."""
    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ConfigError(f"policy checkpoint {str(path)!r} is corrupt or not a checkpoint "
                          f"({type(exc).__name__}: {first})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"policy checkpoint {str(path)!r} is not a layered-atm policy file "
                          f"(missing format tag {CHECKPOINT_FORMAT!r})")
    if ckpt.get("format_version") != CHECKPOINT_FORMAT_VERSION:
        raise ConfigError(f"policy checkpoint {str(path)!r} has format_version "
                          f"{ckpt.get('format_version')!r}; this code reads "
                          f"{CHECKPOINT_FORMAT_VERSION}")
    if ckpt.get("obs_spec_version") != OBS_SPEC_VERSION:
        raise ConfigError(f"policy checkpoint {str(path)!r} was trained with observation spec "
                          f"version {ckpt.get('obs_spec_version')!r}, but the simulator produces "
                          f"version "
                          f"{OBS_SPEC_VERSION}; retrain the policy")
    for key in ("model_config", "train_config", "state_dict"):
        if not isinstance(ckpt.get(key), dict):
            raise ConfigError(f"policy checkpoint {str(path)!r} lacks {key!r} (a mapping)")
    if not isinstance(ckpt.get("metrics", {}), dict):
        raise ConfigError(f"policy checkpoint {str(path)!r}: 'metrics' must be a mapping")
    return ckpt


def load_policy(name_or_path: str | Path = "default", device: str = "cpu",
                deterministic: bool = True) -> MARLPolicy:
    """Load a shipped policy by name (``"default"``) or a checkpoint file by path.

    The network is rebuilt from the checkpoint's own model config (activation, sizes,
    action bounds) and the weights are loaded strictly, so what runs is exactly what
    was trained. Raises :class:`ConfigError` for a missing, corrupt or mismatching file.
    """
    path = resolve_checkpoint(name_or_path)
    ckpt = read_checkpoint(path)
    try:
        mc = ModelConfig.from_dict(ckpt["model_config"])
    except ConfigError as exc:
        raise ConfigError(f"policy checkpoint {str(path)!r} has an invalid model_config: "
                          f"{exc}") from None
    try:
        tc = TrainConfig.from_dict(ckpt["train_config"])
    except ConfigError as exc:
        raise ConfigError(f"policy checkpoint {str(path)!r} has an invalid train_config: "
                          f"{exc}") from None
    actor = Actor(mc)
    try:
        actor.load_state_dict(ckpt["state_dict"], strict=True)
    except RuntimeError as exc:
        raise ConfigError(f"policy checkpoint {str(path)!r}: weights do not match the network "
                          f"described by its model_config ({str(exc).splitlines()[0]})") from None
    return MARLPolicy(actor, mc, tc, ckpt.get("metrics", {}), deterministic=deterministic,
                      device=device)
