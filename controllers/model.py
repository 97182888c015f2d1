"""The learned flow-shaping policy's networks (paper Sec. IV-C) and the configs that
rebuild them exactly.

* :class:`ModelSettings` - what a training run chooses about the model: layer sizes,
  activation, what the second action means, reflection symmetry (the ``model`` group
  of :class:`controllers.train_config.TrainConfig`).
* :class:`ModelConfig` - those settings plus what follows from the observation layout
  and the dynamics profile (input sizes, actuator bounds, speed range): everything
  needed to rebuild the actor, saved in every policy checkpoint
  (:mod:`controllers.checkpoint`).
* :class:`Actor` (shared by all aircraft, decentralized): the 20-number
  rotation-invariant observation (phase one-hot encoded) through an ego MLP; the
  ego-frame neighbour set (variable size, masked) through a small attention encoder in
  the spirit of InforMARL (query = ego embedding, keys/values = neighbour embeddings);
  both into a Beta distribution per actuator, mapped onto the actuator bounds of the
  dynamics profile (turn rate rad/s, acceleration m/s^2).
* :class:`Critic` (centralized, training only): the same kind of encoder on the agent
  plus the pooled embeddings of all aircraft active in the episode.
* :func:`obs_tensors` - an observation's network inputs as tensors.

Every config field is checked against its declared type and the bounds it declares
(:func:`layered_atm.validation.spec`) before any network is built; sizes are bounded
(:data:`MAX_WIDTH` features per layer, :data:`MAX_ATTN_LAYERS`, :data:`MAX_ATTN_HEADS`),
so a checkpoint cannot ask for an absurd allocation.

Units: the actor outputs SI commands (rad/s, m/s^2); speeds are m/s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from layered_atm.config import DynamicsConfig
from layered_atm.observations import (
    MIRROR_SIGN,
    NEIGHBOR_DIM,
    NEIGHBOR_MIRROR_SIGN,
    OBS,
    OBS_DIM,
    OBS_SPEC_VERSION,
    V_REF_MPS,
    Observation,
)
from layered_atm.validation import ConfigError, build, check_fields, spec

# model sizes a checkpoint may ask for (larger is refused before any allocation): layer
# width (features) of the MLPs and of the neighbour embedding, attention layers, heads
MAX_WIDTH = 4096
MAX_ATTN_LAYERS = 16
MAX_ATTN_HEADS = 64
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU, "gelu": nn.GELU}
SPEED_ACTIONS = ("acceleration", "setpoint", "envelope")


def plain_data(tree: Any) -> Any:  # noqa: ANN401
    """``tree`` (nested dicts, lists, tuples) with every tuple as a list: the form a
    config takes in JSON, YAML and checkpoint files."""
    if isinstance(tree, dict):
        return {k: plain_data(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [plain_data(v) for v in tree]
    return tree


# ============================================================================ configs
@dataclass
class ModelSettings:
    """What a training run chooses about the model.

    ``hidden``: width (features) of the ego MLP and the heads; ``embed``: width of the
    neighbour embedding (the per-neighbour cost dominates, so it is kept small), split
    over ``attn_heads`` heads in each of ``attn_layers`` attention layers.

    ``speed_action`` says what the second action means (see :class:`ModelConfig`);
    ``envelope_margin`` scales the turn envelope for ``"envelope"``.

    ``reflection_symmetric``: the actor is made exactly equivariant to mirroring the world
    (:data:`layered_atm.observations.MIRROR_SIGN`): its Beta logits are the mean of the
    network's logits for the observation and, mirrored back (the turn rate's alpha and
    beta swapped, which maps omega onto -omega), for the mirrored observation. A left turn
    is then flown as the mirror image of the same right turn (two network passes per
    decision).
    """

    hidden: int = spec(64, ge=1, le=MAX_WIDTH)
    embed: int = spec(32, ge=1, le=MAX_WIDTH)
    attn_layers: int = spec(1, ge=0, le=MAX_ATTN_LAYERS)
    attn_heads: int = spec(2, ge=1, le=MAX_ATTN_HEADS)
    activation: str = spec("tanh", choices=sorted(ACTIVATIONS))
    speed_action: str = spec("acceleration", choices=SPEED_ACTIONS)
    envelope_margin: float = spec(1.0, gt=0)
    reflection_symmetric: bool = False

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first field not of its declared type or
        out of its bounds, or an ``embed`` that the heads do not divide."""
        check_fields(self)
        if self.embed % self.attn_heads:
            raise ConfigError(
                f"embed={self.embed} must be divisible by attn_heads={self.attn_heads}"
            )


@dataclass
class ModelConfig(ModelSettings):
    """Everything needed to rebuild the actor/critic exactly (saved in checkpoints): the
    :class:`ModelSettings` plus

    * ``obs_dim``, ``neighbor_dim``, ``obs_spec_version``: the observation layout, which
      must be this code's (:mod:`layered_atm.observations`);
    * ``action_low``/``action_high`` = (omega rad/s, a m/s^2) bounds of the dynamics
      profile;
    * ``speed_range`` (v_min, v_max) m/s and ``speed_gain`` 1/s, for the target-speed
      actions.

    ``speed_action`` says what the second action ``x`` in [0, 1] means:

    * ``"acceleration"``: ``a = a_min + x (a_max - a_min)``;
    * ``"setpoint"``: a target speed ``v* = v_min + x (v_max - v_min)`` (``speed_range``,
      m/s), flown by a proportional throttle ``a = clip(speed_gain (v* - v), a_min,
      a_max)``, ``v`` the aircraft's speed (observation entry ``OBS.speed``). Braking for
      a turn is then one choice among many, not the edge of the range, and holding a
      speed needs no exact balance of the command.
    * ``"envelope"``: as ``"setpoint"``, with the top of the range at the aircraft's turn
      envelope: ``v* = v_min + x (v_cap - v_min)``, ``v_cap = clip(envelope_margin
      v_env, v_min, v_max)``, ``v_env`` the fastest speed from which the turn onto the
      next alignment gate can still be flown (``Observation.turn_envelope_mps``, from the
      aircraft's own state and corridor). The policy chooses how much slower than the
      envelope to fly (queueing, merging); it cannot choose to overshoot a turn.
    """

    obs_dim: int = spec(OBS_DIM, choices=(OBS_DIM,))
    neighbor_dim: int = spec(NEIGHBOR_DIM, choices=(NEIGHBOR_DIM,))
    action_low: tuple[float, float] = (-0.075, -1.0)
    action_high: tuple[float, float] = (0.075, 2.0)
    obs_spec_version: int = spec(OBS_SPEC_VERSION, choices=(OBS_SPEC_VERSION,))
    speed_range: tuple[float, float] = (0.0, 0.0)  # (v_min, v_max) m/s
    speed_gain: float = spec(1.0, gt=0)  # 1/s, for "setpoint" and "envelope"

    @classmethod
    def from_settings(cls, settings: ModelSettings, dynamics: DynamicsConfig) -> ModelConfig:
        """The model a run with these settings trains under these dynamics."""
        return cls(
            **dataclasses.asdict(settings),
            action_low=(-dynamics.omega_max_radps, dynamics.a_min_mps2),
            action_high=(dynamics.omega_max_radps, dynamics.a_max_mps2),
            speed_range=(dynamics.v_min_mps, dynamics.v_max_mps),
        )

    def to_dict(self) -> dict[str, Any]:
        return plain_data(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Any) -> ModelConfig:  # noqa: ANN401
        """A validated model config from :meth:`to_dict` (a checkpoint's
        ``model_config``); missing fields keep their defaults, pairs may be lists."""
        return build(cls, data)

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad field (type, bounds, see
        :class:`ModelSettings`) or inconsistent pair of fields, before any network is
        built."""
        super().validate()
        if not all(lo < hi for lo, hi in zip(self.action_low, self.action_high)):
            raise ConfigError(
                f"action_low={list(self.action_low)} must lie below "
                f"action_high={list(self.action_high)} in each component"
            )
        if not 0.0 <= self.speed_range[0] <= self.speed_range[1]:
            raise ConfigError(
                f"speed_range={list(self.speed_range)} must be [v_min, v_max] "
                "m/s with 0 <= v_min <= v_max"
            )
        if self.reflection_symmetric and self.action_low[0] != -self.action_high[0]:
            raise ConfigError(
                "reflection_symmetric needs a turn-rate range symmetric about 0, "
                f"got action_low[0]={self.action_low[0]}, "
                f"action_high[0]={self.action_high[0]}"
            )


# ============================================================================ networks
def _input_features(vector: torch.Tensor) -> torch.Tensor:
    """Observation vector (..., 20) -> network input (..., 22): the phase number
    (entry ``OBS.phase``, 1/2/3, 0 when inactive) becomes a one-hot of the three phases."""
    phase = vector[..., OBS.phase : OBS.phase + 1]
    onehot = torch.cat([(phase == 1).float(), (phase == 2).float(), (phase == 3).float()], -1)
    return torch.cat([vector[..., : OBS.phase], onehot, vector[..., OBS.phase + 1 :]], -1)


def _mlp(sizes: list[int], act: type[nn.Module], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(act())
    return nn.Sequential(*layers)


class GraphEncoder(nn.Module):
    """Ego MLP + masked multi-head attention of the ego over its neighbour set.

    Input: observation vector ``(B, 20)``, neighbours ``(B, K, 5)``, mask ``(B, K)``.
    Output ``(B, 2 * hidden)``: ego embedding (``hidden``) and the aggregated neighbour
    message (``hidden``, zero when no neighbour is in range). Neighbours are embedded
    with ``embed`` features; each attention layer adds its message to the ego query
    (residual), so several layers stack:

        e = ego(x),  h_j = nbr(n_j)                 for the observed neighbours j
        per layer, heads of width d = embed / heads:
          q = W_q q_in + b_q,  [k_j, v_j] = W_kv h_j + b_kv
          w_j = softmax_j(q . k_j / sqrt(d))        over the observed j of the row
          msg = act(W_o sum_j w_j v_j + b_o) [any observed],  q_in = q_in + msg

    Only the observed neighbours pass through the network: their rows are packed (about
    a third of the ``K`` slots in training) and the softmax and the weighted sum run per
    row over the packed pairs (``scatter_reduce`` / ``index_add``), which equals the
    dense masked attention (-inf bias on unobserved slots) to float32 rounding and
    costs half as much, forward and backward.
    """

    def __init__(self, mc: ModelConfig) -> None:
        super().__init__()
        act = ACTIVATIONS[mc.activation]
        self.ego = _mlp([mc.obs_dim + 2, mc.hidden, mc.hidden], act)
        self.nbr = _mlp([mc.neighbor_dim, mc.embed, mc.embed], act)
        self.heads = mc.attn_heads
        self.layers = nn.ModuleList()
        for _ in range(mc.attn_layers):
            self.layers.append(
                nn.ModuleDict(
                    {
                        "q": nn.Linear(mc.hidden, mc.embed),
                        "kv": nn.Linear(mc.embed, 2 * mc.embed),
                        "o": nn.Linear(mc.embed, mc.hidden),
                    }
                )
            )
        self.act = act()
        self.out_dim = 2 * mc.hidden

    def forward(
        self, vector: torch.Tensor, neighbors: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        e = self.ego(_input_features(vector))
        if not self.layers:
            return torch.cat([e, torch.zeros_like(e)], -1)
        B = mask.shape[0]
        D = self.layers[0]["kv"].in_features
        H, dh = self.heads, D // self.heads
        row = mask.nonzero()[:, 0]  # the row of each observed neighbour, (M,)
        h = self.nbr(neighbors[mask])  # (M, D)
        any_n = mask.any(-1, keepdim=True)  # (B, 1)
        row_h = row.unsqueeze(-1).expand(-1, H)
        q_in, msg = e, torch.zeros_like(e)
        for layer in self.layers:
            q = layer["q"](q_in).view(B, H, dh)
            kv = layer["kv"](h)
            k, v = kv[:, :D].view(-1, H, dh), kv[:, D:].view(-1, H, dh)
            s = (q[row] * k).sum(-1) / math.sqrt(dh)  # (M, H)
            top = s.new_full((B, H), -math.inf).scatter_reduce(0, row_h, s.detach(), "amax")
            ex = (s - top[row]).exp()
            w = ex / ex.new_zeros(B, H).index_add(0, row, ex)[row]
            m = v.new_zeros(B, H, dh).index_add(0, row, w.unsqueeze(-1) * v).view(B, D)
            msg = self.act(layer["o"](m)) * any_n
            q_in = q_in + msg
        return torch.cat([e, msg], -1)


class Actor(nn.Module):
    """Decentralized actor: graph encoder -> Beta(alpha, beta) per actuator."""

    def __init__(self, mc: ModelConfig) -> None:
        super().__init__()
        mc.validate()
        self.mc = mc
        self.encoder = GraphEncoder(mc)
        act = ACTIVATIONS[mc.activation]
        self.head = nn.Sequential(
            _mlp([self.encoder.out_dim, mc.hidden], act), nn.Linear(mc.hidden, 4)
        )
        nn.init.orthogonal_(self.head[-1].weight, 0.01)
        nn.init.zeros_(self.head[-1].bias)
        self.register_buffer("low", torch.tensor(mc.action_low, dtype=torch.float32))
        self.register_buffer("high", torch.tensor(mc.action_high, dtype=torch.float32))
        self.speed_action = mc.speed_action
        self.v_lo, self.v_hi = mc.speed_range
        self.speed_gain = mc.speed_gain
        self.envelope_margin = mc.envelope_margin
        self.register_buffer("mirror", torch.from_numpy(MIRROR_SIGN.copy()), persistent=False)
        self.register_buffer(
            "mirror_nb", torch.from_numpy(NEIGHBOR_MIRROR_SIGN.copy()), persistent=False
        )

    def logits(
        self, vector: torch.Tensor, neighbors: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """Pre-softplus Beta parameters ``(B, 4)``: alpha (turn, speed), beta (turn, speed);
        for ``reflection_symmetric`` the mean over the observation and its mirror image."""
        if not self.mc.reflection_symmetric:
            return self.head(self.encoder(vector, neighbors, mask))
        both = self.head(
            self.encoder(
                torch.cat([vector, vector * self.mirror]),
                torch.cat([neighbors, neighbors * self.mirror_nb]),
                torch.cat([mask, mask]),
            )
        )
        own, mirrored = both.chunk(2)
        return 0.5 * (own + mirrored[..., [2, 1, 0, 3]])

    def dist(
        self, vector: torch.Tensor, neighbors: torch.Tensor, mask: torch.Tensor
    ) -> torch.distributions.Beta:
        """The Beta distribution of the unit-interval action ``(B, 2)``."""
        out = self.logits(vector, neighbors, mask)
        ab = 1.0 + F.softplus(out + 0.5413)  # softplus(0.5413) = 1: alpha = beta = 2 at init
        # alpha, beta > 1 by construction and every scored value lies inside (0, 1), so
        # torch's argument checks are skipped: same numbers, a tenth faster to fit
        return torch.distributions.Beta(ab[..., :2], ab[..., 2:], validate_args=False)

    def _top_speed(self, turn_envelope: torch.Tensor | None) -> torch.Tensor | float:
        """Top of the target-speed range (m/s): v_max, or for ``"envelope"`` the clipped
        turn envelope ``turn_envelope (...)``."""
        if self.speed_action != "envelope":
            return self.v_hi
        if turn_envelope is None:
            raise ConfigError(
                'speed_action="envelope" needs the turn envelope (Observation.turn_envelope_mps)'
            )
        return torch.clamp(self.envelope_margin * turn_envelope, self.v_lo, self.v_hi)

    def to_command(
        self, x: torch.Tensor, vector: torch.Tensor, turn_envelope: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Unit-interval sample ``(..., 2)`` -> SI command (omega rad/s, a m/s^2), for the
        aircraft whose observation is ``vector (..., OBS_DIM)`` and turn envelope
        ``turn_envelope (...)`` m/s (needed by ``speed_action="envelope"`` only)."""
        cmd = self.low + x * (self.high - self.low)
        if self.speed_action == "acceleration":
            return cmd
        target = self.v_lo + x[..., 1] * (self._top_speed(turn_envelope) - self.v_lo)
        speed = vector[..., OBS.speed] * V_REF_MPS
        accel = torch.clamp(self.speed_gain * (target - speed), self.low[1], self.high[1])
        return torch.stack([cmd[..., 0], accel], -1)

    def to_unit(
        self, cmd: torch.Tensor, vector: torch.Tensor, turn_envelope: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Inverse of :meth:`to_command`: the unit-interval action ``(..., 2)`` that
        :meth:`to_command` maps onto the SI command ``cmd (..., 2)`` (clipped to [0, 1];
        exact wherever the command is reachable)."""
        x = (cmd - self.low) / (self.high - self.low)
        if self.speed_action != "acceleration":
            target = vector[..., OBS.speed] * V_REF_MPS + cmd[..., 1] / self.speed_gain
            # an envelope at v_min leaves one reachable target: any x maps onto it
            span = torch.clamp(
                torch.as_tensor(self._top_speed(turn_envelope) - self.v_lo), min=1e-6
            )
            x = torch.stack([x[..., 0], (target - self.v_lo) / span], -1)
        return x.clamp(0.0, 1.0)

    def deterministic(
        self,
        vector: torch.Tensor,
        neighbors: torch.Tensor,
        mask: torch.Tensor,
        turn_envelope: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Mean of the Beta, mapped onto the actuator bounds (SI)."""
        return self.to_command(self.dist(vector, neighbors, mask).mean, vector, turn_envelope)


class Critic(nn.Module):
    """Centralized critic (training only): each agent's own embedding, the mean- and
    max-pooled embeddings of all aircraft active in the same episode (the global
    state, permutation invariant), the share of aircraft still active and the elapsed
    share of the episode (so time-outs are predictable and can be treated as terminal).
    Inputs are grouped per episode ``(B, N, ...)``; ``neighbors``/``mask`` are accepted
    for interface symmetry with the actor (the pooled context already covers them).

        z_i = ego(x_i),  c = [mean_active z, max_active z, active share, time share]
        V_i = head([z_i, c])

    The head's first layer is applied as ``W_z z_i + (W_c c + b)``, its context term once
    per episode and broadcast to the episode's agents: the same linear map as on the
    concatenation (to float32 rounding), without building it."""

    def __init__(self, mc: ModelConfig) -> None:
        super().__init__()
        mc.validate()
        act = ACTIVATIONS[mc.activation]
        self.ego = _mlp([mc.obs_dim + 2, mc.hidden, mc.hidden], act)
        self.head = nn.Sequential(
            _mlp([3 * mc.hidden + 2, mc.hidden], act), nn.Linear(mc.hidden, 1)
        )
        nn.init.orthogonal_(self.head[-1].weight, 1.0)

    def forward(
        self,
        vector: torch.Tensor,
        neighbors: torch.Tensor,
        mask: torch.Tensor,
        active: torch.Tensor,
        time_frac: torch.Tensor,
    ) -> torch.Tensor:
        N = vector.shape[1]
        z = self.ego(_input_features(vector))  # (B, N, H)
        a = active.float().unsqueeze(-1)
        cnt = a.sum(1)
        mean = (z * a).sum(1) / cnt.clamp(min=1.0)
        mx = torch.where(a > 0, z, torch.full_like(z, -1.0)).amax(1)  # tanh range
        context = torch.cat([mean, mx, cnt / N, time_frac.view(-1, 1)], -1)  # (B, 2H + 2)
        # the first head layer on [z, context]: its context columns once per episode
        first, hidden = self.head[0][0], z.shape[-1]
        pre = F.linear(z, first.weight[:, :hidden]) + F.linear(
            context, first.weight[:, hidden:], first.bias
        ).unsqueeze(1)
        return self.head[1](self.head[0][1](pre)).squeeze(-1)


def obs_tensors(
    obs: Observation | dict[str, np.ndarray], device: torch.device
) -> tuple[torch.Tensor, ...]:
    """(vector, neighbors, mask, active) as tensors of shapes (E,N,20), (E,N,K,5), (E,N,K),
    (E,N), from an :class:`Observation` or a dict of those four arrays."""
    get = obs.get if isinstance(obs, dict) else lambda k: getattr(obs, k)
    return (
        torch.as_tensor(get("vector"), device=device),
        torch.as_tensor(get("neighbors"), dtype=torch.float32, device=device),
        torch.as_tensor(get("neighbor_mask"), device=device),
        torch.as_tensor(get("active"), device=device),
    )
