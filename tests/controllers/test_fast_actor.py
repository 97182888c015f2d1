"""The compiled fast path flies the trained actor as the torch forward pass does, and a
row's command does not depend on the batch it is computed in."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from controllers.fast_actor import PARALLEL_ROWS, FastActor, FastPolicy, tanh32
from controllers.model import Actor, ModelConfig
from controllers.policy import load_policy
from controllers.rule_based import RuleBasedController
from layered_atm import BatchedCorridorSim, DynamicsConfig, EnvConfig, load_network


def rows_of(profile: str) -> tuple[np.ndarray, ...]:
    """Observation rows of rule-based traffic on combined (vector, neighbours, mask,
    envelope), a few steps apart."""
    dyn = DynamicsConfig.from_profile(profile)
    cfg = EnvConfig(dynamics=dyn, episode_s=400)
    sim = BatchedCorridorSim(load_network("combined"), 40, 2, config=cfg, seed=3)
    ctl, obs, out = RuleBasedController(dyn), sim.obs, []
    for t in range(160):
        obs = sim.step(ctl.act(obs)).obs
        if t % 40 == 39:
            out.append(
                (
                    obs.vector.reshape(-1, 20),
                    obs.neighbors.reshape(-1, *obs.neighbors.shape[2:]),
                    obs.neighbor_mask.reshape(-1, obs.neighbor_mask.shape[-1]),
                    obs.turn_envelope_mps.reshape(-1).astype(np.float32),
                )
            )
    return tuple(np.concatenate(a) for a in zip(*out))


def torch_forward(actor: Actor, v, n, m, e) -> tuple[np.ndarray, np.ndarray]:
    """The actor's torch forward pass in float64, the oracle of the float32 fast path:
    torch's own float32 pass on the same rows differs between processes by up to 2.3e-5
    (measured: 1 process in 10 under pytest), its float64 pass by rounding only."""
    ref = copy.deepcopy(actor).double()
    f64 = torch.float64
    args = (torch.as_tensor(v, dtype=f64), torch.as_tensor(n, dtype=f64), torch.as_tensor(m))
    with torch.no_grad():
        unit = ref.dist(*args).mean.numpy()
        cmd = ref.deterministic(*args, torch.as_tensor(e, dtype=f64)).numpy()
    return unit, cmd


@pytest.mark.parametrize("name,profile", [("default", "paper"), ("authors_code", "authors_code")])
def test_fast_path_equals_the_torch_forward_pass(name, profile):
    pol = load_policy(name)
    fast = FastActor(pol.actor)
    v, n, m, e = rows_of(profile)
    unit, cmd = torch_forward(pol.actor, v, n, m, e)
    np.testing.assert_allclose(fast.unit_action(v, n, m), unit, rtol=0, atol=1e-6)
    got = fast.command(v, n, m, e)
    np.testing.assert_allclose(got[:, 0], cmd[:, 0], rtol=0, atol=1e-6)  # rad/s
    # m/s^2: a target speed, 1e-6 of the unit action times the speed span (59 m/s)
    span = pol.actor.mc.speed_range[1] - pol.actor.mc.speed_range[0]
    np.testing.assert_allclose(got[:, 1], cmd[:, 1], rtol=0, atol=1e-6 * span)


def test_beta_parameters_are_the_torch_distributions():
    """What the trainer's rollouts sample from: alpha and beta of :meth:`Actor.dist`, in
    the order ``(alpha_0, alpha_1, beta_0, beta_1)``, to float32 rounding."""
    pol = load_policy("default")
    v, n, m, _ = rows_of("paper")
    ref = copy.deepcopy(pol.actor).double()
    f64 = torch.float64
    with torch.no_grad():
        d = ref.dist(
            torch.as_tensor(v, dtype=f64), torch.as_tensor(n, dtype=f64), torch.as_tensor(m)
        )
    want = torch.cat([d.concentration1, d.concentration0], dim=-1).numpy()
    got = FastActor(pol.actor).beta_parameters(v, n, m)
    assert got.shape == want.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=0)


@pytest.mark.parametrize("activation", ["relu", "elu", "silu", "gelu"])
@pytest.mark.parametrize("speed_action", ["acceleration", "envelope"])
def test_other_model_settings(activation, speed_action):
    torch.manual_seed(0)
    mc = ModelConfig(
        activation=activation,
        speed_action=speed_action,
        attn_layers=2,
        speed_range=(30.0, 90.0),
    )
    actor = Actor(mc)
    for p in actor.parameters():  # weights of a trained size, not the near-zero init
        p.data.normal_(0.0, 0.3)
    v, n, m, e = rows_of("paper")
    unit, cmd = torch_forward(actor, v, n, m, e)
    fast = FastActor(actor)
    np.testing.assert_allclose(fast.unit_action(v, n, m), unit, rtol=0, atol=1e-6)
    got = fast.command(v, n, m, e)
    np.testing.assert_allclose(got[:, 0], cmd[:, 0], rtol=0, atol=1e-6)
    # a target speed: 1e-6 of the unit action times the 60 m/s speed span
    np.testing.assert_allclose(got[:, 1], cmd[:, 1], rtol=0, atol=1e-4)


def test_a_rows_command_does_not_depend_on_the_batch():
    fast = FastActor(load_policy("default").actor)
    v, n, m, e = rows_of("paper")
    full = fast.command(v, n, m, e)
    rng = np.random.default_rng(0)
    for size in (1, 7, 64, 65, PARALLEL_ROWS - 5):
        idx = rng.choice(len(v), size, replace=False)
        np.testing.assert_array_equal(fast.command(v[idx], n[idx], m[idx], e[idx]), full[idx])


@pytest.mark.parametrize("threads", [1, 2])
def test_large_batches_on_threads_give_the_same_rows(threads):
    """A batch large enough to be shared among threads: every row's command is the one
    it gets in a small batch on one thread."""
    fast = FastActor(load_policy("default").actor, threads=threads)
    v, n, m, e = rows_of("paper")
    small = fast.command(v, n, m, e)
    copies = -(-(4 * PARALLEL_ROWS + 100) // len(v))
    idx = np.random.default_rng(1).permutation(np.tile(np.arange(len(v)), copies))
    np.testing.assert_array_equal(fast.command(v[idx], n[idx], m[idx], e[idx]), small[idx])


def test_fast_policy_acts_like_the_policy():
    pol = load_policy("default")
    sim = BatchedCorridorSim(load_network("merge"), 12, 2, EnvConfig(episode_s=200), seed=1)
    obs = sim.obs
    for _ in range(50):
        obs = sim.step(RuleBasedController().act(obs)).obs
    got, want = FastPolicy(pol).act(obs), pol.act(obs)
    assert got.shape == want.shape == (2, 12, 2) and got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    assert (got[~obs.active] == 0).all()


def test_a_fast_policy_pickles():
    import pickle

    fast = FastPolicy(load_policy("default"))
    fast.actor.threads = 2
    v, n, m, e = rows_of("paper")
    idx = np.tile(np.arange(len(v)), -(-(PARALLEL_ROWS + 1) // len(v)))
    want = fast.actor.command(v[idx], n[idx], m[idx], e[idx])
    again = pickle.loads(pickle.dumps(fast))
    np.testing.assert_array_equal(again.actor.command(v[idx], n[idx], m[idx], e[idx]), want)


def test_tanh_approximation_is_within_a_few_float32_ulps_of_tanh():
    """The kernel's rational tanh against the exact tanh (float64) over [-12, 12] and
    near 0, where the relative error matters: within 3.3e-7 (5.5 float32 ulps)."""
    from numba import njit

    x = np.concatenate([np.linspace(-12, 12, 200_001), np.geomspace(1e-8, 1.0, 20_001)]).astype(
        np.float32
    )
    x = np.concatenate([x, -x])
    got = njit(error_model="numpy")(lambda a: np.array([tanh32(v) for v in a]))(x)
    assert got.dtype == np.float32
    exact = np.tanh(x.astype(np.float64))
    assert np.abs(got - exact).max() <= 3.3e-7
    small = np.abs(x) < 0.5
    assert (np.abs(got - exact)[small] <= 4e-7 * np.abs(exact[small]) + 1e-12).all()
    assert (np.sign(got) == np.sign(x)).all() and (np.abs(got) <= 1).all()


def test_every_model_activation_has_a_kernel():
    from controllers import fast_actor, model

    assert set(fast_actor.ACTIVATIONS) == set(model.ACTIVATIONS)
