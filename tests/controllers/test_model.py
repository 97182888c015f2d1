"""The networks' batched forward passes against direct transcriptions of their math.

:class:`~controllers.model.GraphEncoder` packs the observed neighbours and runs the
softmax per row over the packed pairs; :class:`~controllers.model.Critic` applies its
head's first layer as two products (agent and episode context). The references below
are the plain forms: dense masked attention over all ``K`` slots (``-1e9`` bias on the
unobserved ones) and the head on the concatenated input. Outputs and parameter
gradients agree to float32 rounding, for random sizes, masks (rows with no neighbour,
rows with all slots observed) and garbage in the unobserved slots.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.model import (
    Actor,
    Critic,
    GraphEncoder,
    ModelConfig,
    ModelSettings,
    _input_features,
)
from layered_atm.config import DynamicsConfig
from layered_atm.observations import NEIGHBOR_DIM, OBS, OBS_DIM


def dense_encoder(enc: GraphEncoder, vector, neighbors, mask) -> torch.Tensor:  # noqa: ANN001
    """Masked multi-head attention over all K slots, written out."""
    e = enc.ego(_input_features(vector))
    if not enc.layers:
        return torch.cat([e, torch.zeros_like(e)], -1)
    h = enc.nbr(neighbors)
    B, K, D = h.shape
    H, dh = enc.heads, D // enc.heads
    any_n = mask.any(-1, keepdim=True)
    bias = torch.where(mask, 0.0, -1e9).view(B, 1, 1, K)
    q_in, msg = e, torch.zeros_like(e)
    for layer in enc.layers:
        q = layer["q"](q_in).view(B, H, 1, dh)
        k, v = layer["kv"](h).view(B, K, 2, H, dh).permute(2, 0, 3, 1, 4)
        w = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dh) + bias, -1)
        msg = enc.act(layer["o"]((w @ v).reshape(B, D))) * any_n
        q_in = q_in + msg
    return torch.cat([e, msg], -1)


def concatenated_critic(critic: Critic, vector, active, time_frac) -> torch.Tensor:  # noqa: ANN001
    """The critic's head on [z, mean, max, share, time] built in full."""
    N = vector.shape[1]
    z = critic.ego(_input_features(vector))
    a = active.float().unsqueeze(-1)
    cnt = a.sum(1, keepdim=True)
    mean = (z * a).sum(1, keepdim=True) / cnt.clamp(min=1.0)
    mx = torch.where(a > 0, z, torch.full_like(z, -1.0)).amax(1, keepdim=True)
    share = (cnt / N).expand(*z.shape[:2], 1)
    tf = time_frac.view(-1, 1, 1).expand(*z.shape[:2], 1)
    g = torch.cat([z, mean.expand_as(z), mx.expand_as(z), share, tf], -1)
    return critic.head(g).squeeze(-1)


def _config(layers: int, heads: int, embed_per_head: int, activation: str) -> ModelConfig:
    settings = ModelSettings(
        hidden=24,
        embed=heads * embed_per_head,
        attn_layers=layers,
        attn_heads=heads,
        activation=activation,
        speed_action="setpoint",
    )
    return ModelConfig.from_settings(settings, DynamicsConfig.from_profile("paper"))


def _inputs(seed: int, B: int, K: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    vector = torch.rand(B, OBS_DIM, generator=g) * 2 - 1
    vector[:, OBS.phase] = torch.randint(0, 4, (B,), generator=g).float()
    neighbors = torch.randn(B, K, NEIGHBOR_DIM, generator=g) * 3  # garbage where unobserved
    mask = torch.rand(B, K, generator=g) < torch.rand(B, 1, generator=g)
    mask[0] = False  # a row with no neighbour
    mask[1] = True  # a row with every slot observed
    return vector, neighbors, mask


def _grads(module: torch.nn.Module, out: torch.Tensor, seed: int) -> list[torch.Tensor]:
    module.zero_grad(set_to_none=True)
    weight = torch.randn(out.shape, generator=torch.Generator().manual_seed(seed))
    (out * weight).sum().backward()
    return [p.grad.clone() for p in module.parameters() if p.grad is not None]


@settings(max_examples=25, deadline=None)
@given(
    layers=st.integers(0, 3),
    heads=st.sampled_from([1, 2, 4]),
    embed_per_head=st.integers(1, 8),
    activation=st.sampled_from(["tanh", "relu", "silu"]),
    B=st.integers(2, 40),
    K=st.integers(1, 7),
    seed=st.integers(0, 10_000),
)
def test_the_packed_attention_is_the_dense_masked_attention(
    layers: int, heads: int, embed_per_head: int, activation: str, B: int, K: int, seed: int
) -> None:
    torch.manual_seed(seed)
    enc = GraphEncoder(_config(layers, heads, embed_per_head, activation))
    vector, neighbors, mask = _inputs(seed, B, K)
    out, ref = enc(vector, neighbors, mask), dense_encoder(enc, vector, neighbors, mask)
    np.testing.assert_allclose(out.detach().numpy(), ref.detach().numpy(), atol=1e-5, rtol=1e-5)
    for g, g_ref in zip(_grads(enc, out, seed), _grads(enc, ref, seed), strict=True):
        np.testing.assert_allclose(g.numpy(), g_ref.numpy(), atol=1e-4, rtol=1e-4)


def test_unobserved_slots_do_not_reach_the_actor() -> None:
    """Whatever the unobserved slots hold, the actor's output is the same, bit for bit."""
    torch.manual_seed(0)
    actor = Actor(_config(1, 2, 16, "tanh"))
    vector, neighbors, mask = _inputs(3, 30, 6)
    other = torch.where(mask.unsqueeze(-1), neighbors, torch.full_like(neighbors, 1e6))
    with torch.no_grad():
        a = actor.logits(vector, neighbors, mask)
        b = actor.logits(vector, other, mask)
    assert torch.equal(a, b)


@pytest.mark.parametrize("n_agents", [1, 5, 12])
def test_the_critic_head_is_the_head_on_the_concatenation(n_agents: int) -> None:
    torch.manual_seed(n_agents)
    critic = Critic(_config(1, 2, 16, "tanh"))
    g = torch.Generator().manual_seed(n_agents)
    B = 33
    vector = torch.rand(B, n_agents, OBS_DIM, generator=g) * 2 - 1
    vector[..., OBS.phase] = torch.randint(0, 4, (B, n_agents), generator=g).float()
    active = torch.rand(B, n_agents, generator=g) < 0.7
    active[0] = False  # an episode with no aircraft active
    time_frac = torch.rand(B, generator=g)
    out = critic(vector, None, None, active, time_frac)
    ref = concatenated_critic(critic, vector, active, time_frac)
    assert out.shape == (B, n_agents)
    np.testing.assert_allclose(out.detach().numpy(), ref.detach().numpy(), atol=1e-5, rtol=1e-5)
    for a, b in zip(_grads(critic, out, 1), _grads(critic, ref, 1), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-4, rtol=1e-4)
