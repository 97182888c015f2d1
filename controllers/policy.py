"""The learned flow-shaping policy at execution time.

:func:`load_policy` rebuilds the trained actor from a checkpoint
(:mod:`controllers.checkpoint`): the network from the checkpoint's own ``model_config``
(type- and range-checked first, :meth:`controllers.model.ModelConfig.validate`: a wrong
type or an absurd size is refused before anything is allocated), then its weights
(``strict=True``: key by key, shape by shape). :class:`MARLPolicy` runs it per aircraft.

Executing a policy needs no training code: this module imports the model and the
checkpoint format only. The run's training config travels as plain data
(``MARLPolicy.train_config``, the nested ``TrainConfig.to_dict()`` layout);
``controllers.train_config.TrainConfig.from_dict`` rebuilds it where a training setting
is needed.

``load_policy("default")`` loads the shipped policy trained under the ``paper`` dynamics
profile, ``load_policy("authors_code")`` the one trained under that profile; any other
argument is a file path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from controllers.checkpoint import (
    read_checkpoint,
    resolve_checkpoint,
    save_policy_checkpoint,
    trained_dynamics_profile,
)
from controllers.model import Actor, ModelConfig
from layered_atm.observations import Observation
from layered_atm.validation import ConfigError


class MARLPolicy:
    """Shared-parameter actor executed per aircraft (decentralized, actor only).

    :meth:`act` maps an :class:`~layered_atm.Observation` of ``E`` episodes x ``N``
    aircraft to commands ``(E, N, 2)`` float64: turn rate (rad/s), acceleration
    (m/s^2), within the actuator bounds of the dynamics profile it was trained for;
    zero for inactive aircraft. Deterministic (the Beta mean) unless
    ``deterministic=False``.

    ``train_config`` is the run's training config as plain data (nested
    ``TrainConfig.to_dict()`` layout), or None.
    """

    def __init__(
        self,
        actor: Actor,
        model_config: ModelConfig,
        train_config: dict[str, Any] | None = None,
        metrics: dict[str, Any] | None = None,
        deterministic: bool = True,
        device: str | torch.device = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.actor = actor.to(self.device).eval()
        self.model_config = model_config
        self.train_config = train_config
        self.metrics = metrics or {}
        self.deterministic = deterministic

    @property
    def dynamics_profile(self) -> str | None:
        """Dynamics profile the policy was trained under (``paper`` / ``authors_code``;
        None without a training config)."""
        return None if self.train_config is None else trained_dynamics_profile(self.train_config)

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
        env_v = torch.as_tensor(
            np.asarray(obs.turn_envelope_mps, dtype=np.float32), device=self.device
        ).reshape(-1)
        if det:
            cmd = self.actor.deterministic(v, n, m, env_v)
        else:
            d = self.actor.dist(v, n, m)
            cmd = self.actor.to_command(d.sample(), v, env_v)
        cmd = cmd.reshape(*shape, 2).cpu().numpy().astype(np.float64)
        cmd = np.clip(cmd, self.action_low, self.action_high)
        return np.where(np.asarray(obs.active)[..., None], cmd, 0.0)

    def save(self, path: str | Path) -> None:
        """Write this policy as a checkpoint file (:mod:`controllers.checkpoint`); without
        a training config, an empty one (every setting its default)."""
        save_policy_checkpoint(
            path, self.actor, self.model_config, self.train_config or {}, self.metrics
        )


def load_policy(
    name_or_path: str | Path = "default", device: str = "cpu", deterministic: bool = True
) -> MARLPolicy:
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
        raise ConfigError(
            f"policy checkpoint {str(path)!r} has an invalid model_config: {exc}"
        ) from None
    try:
        trained_dynamics_profile(ckpt["train_config"])
    except ConfigError as exc:
        raise ConfigError(
            f"policy checkpoint {str(path)!r} has an invalid train_config: {exc}"
        ) from None
    actor = Actor(mc)
    try:
        actor.load_state_dict(ckpt["state_dict"], strict=True)
    except RuntimeError as exc:
        raise ConfigError(
            f"policy checkpoint {str(path)!r}: weights do not match the network "
            f"described by its model_config ({str(exc).splitlines()[0]})"
        ) from None
    return MARLPolicy(
        actor,
        mc,
        ckpt["train_config"],
        ckpt.get("metrics", {}),
        deterministic=deterministic,
        device=device,
    )
