"""Policy execution and checkpoints: exact rebuild, clear errors, bounds, invariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from controllers import MARLPolicy, load_policy
from controllers.model import Actor, ModelConfig, ModelSettings
from controllers.train import train
from controllers.train_config import TrainConfig
from layered_atm import BatchedCorridorSim, Corridor, EnvConfig, Network, load_network
from layered_atm.config import DynamicsConfig
from layered_atm.validation import ConfigError


def _policy(
    activation: str = "tanh",
    profile: str = "paper",
    seed: int = 0,
    speed_action: str = "acceleration",
) -> MARLPolicy:
    torch.manual_seed(seed)
    tc = TrainConfig.from_dict(
        {
            "env": {"dynamics": {"profile": profile}},
            "model": {
                "activation": activation,
                "hidden": 32,
                "embed": 16,
                "speed_action": speed_action,
            },
        }
    )
    mc = tc.model_config
    actor = Actor(mc)
    with torch.no_grad():  # move away from the near-uniform initial head
        actor.head[-1].weight.normal_(0.0, 0.5)
    return MARLPolicy(actor, mc, tc.to_dict())


def _obs(network: str = "merge", n: int = 8, steps: int = 25, seed: int = 0):
    sim = BatchedCorridorSim(load_network(network), n, 2, config=EnvConfig(), seed=seed)
    obs = sim.reset(seed)
    for _ in range(steps):
        cmd = np.zeros((2, n, 2))
        cmd[..., 1] = 1.0
        obs = sim.step(cmd).obs
    return obs


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = TrainConfig.from_dict(
        {
            "total_steps": 16 * 8 * 2,
            "num_envs": 16,
            "rollout_steps": 8,
            "num_minibatches": 2,
            "update_epochs": 1,
            "eval_every": 2,
            "eval_episodes": 2,
            "checkpoint_every": 2,
            "env": {"episode_s": 30.0},
            "tensorboard": False,
            "progress_bar": False,
            "model": {"hidden": 16, "embed": 8, "activation": "elu", "attn_layers": 2},
        }
    )
    return train(cfg, out), out


def test_loaded_policy_equals_in_memory_trained(trained):
    res, out = trained
    obs = _obs()
    mem = MARLPolicy(res.actor, res.model_config, res.train_config.to_dict())
    for name in ("best.pt", "last.pt"):
        loaded = load_policy(out / name)
        assert loaded.model_config == res.model_config
        assert loaded.train_config == res.train_config.to_dict()
        assert TrainConfig.from_dict(loaded.train_config) == res.train_config
        # the rebuilt network uses the trained activation (ELU), not a default
        assert any(isinstance(m, torch.nn.ELU) for m in loaded.actor.modules())
        assert not any(isinstance(m, torch.nn.Tanh) for m in loaded.actor.modules())
        np.testing.assert_array_equal(loaded.act(obs), mem.act(obs))


def test_checkpoint_roundtrip_preserves_activation(tmp_path):
    obs = _obs()
    for act in ("relu", "silu"):
        pol = _policy(act)
        pol.save(tmp_path / f"{act}.pt")
        np.testing.assert_array_equal(load_policy(tmp_path / f"{act}.pt").act(obs), pol.act(obs))
    # the same weights under another activation would act differently: so equality
    # above really pins the activation
    a = _policy("relu").act(obs)
    b = _policy("silu").act(obs)
    assert not np.allclose(a, b)


def test_corrupt_missing_and_mismatched_checkpoints(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_policy(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ConfigError, match="corrupt"):
        load_policy(bad)
    pol = _policy()
    good = tmp_path / "good.pt"
    pol.save(good)
    ck = torch.load(good, weights_only=True)
    ck2 = dict(ck, obs_spec_version=ck["obs_spec_version"] + 1)
    torch.save(ck2, tmp_path / "spec.pt")
    with pytest.raises(ConfigError, match="observation spec version"):
        load_policy(tmp_path / "spec.pt")
    ck3 = dict(ck, model_config=dict(ck["model_config"], hidden=48))
    torch.save(ck3, tmp_path / "shape.pt")
    with pytest.raises(ConfigError, match="do not match"):
        load_policy(tmp_path / "shape.pt")
    torch.save({"state_dict": ck["state_dict"]}, tmp_path / "nofmt.pt")
    with pytest.raises(ConfigError, match="not a layered-atm policy"):
        load_policy(tmp_path / "nofmt.pt")
    raw = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ConfigError, match="corrupt"):
        load_policy(tmp_path / "trunc.pt")


@pytest.mark.parametrize("speed_action", ["acceleration", "setpoint"])
@pytest.mark.parametrize("profile", ["paper", "authors_code"])
def test_actions_within_actuator_bounds(profile, speed_action):
    dyn = DynamicsConfig.from_profile(profile)
    pol = _policy(profile=profile, speed_action=speed_action)
    obs = _obs("combined", n=12)
    for det in (True, False):
        u = pol.act(obs, deterministic=det)
        assert u.shape == (2, 12, 2) and u.dtype == np.float64
        assert np.all(np.abs(u[..., 0]) <= dyn.omega_max_radps + 1e-12)
        assert np.all((u[..., 1] >= dyn.a_min_mps2 - 1e-12) & (u[..., 1] <= dyn.a_max_mps2 + 1e-12))
        assert np.all(u[~obs.active] == 0.0)


def test_speed_setpoint_action_flies_a_target_speed_with_a_proportional_throttle(tmp_path):
    from layered_atm.observations import V_REF_MPS

    pol = _policy(speed_action="setpoint")
    dyn = DynamicsConfig.from_profile("paper")
    lo, hi = dyn.v_min_mps, dyn.v_max_mps
    vector = torch.zeros((4, pol.model_config.obs_dim))
    # speeds: at the minimum, 50 m/s, 50 m/s, at the maximum
    vector[:, 2] = torch.tensor([lo, 50.0, 50.0, hi]) / V_REF_MPS
    # targets: maximum (full throttle), 50.5 m/s (a gentle 0.5), 30 m/s (full brake), minimum
    x = torch.tensor(
        [[0.5, 1.0], [0.5, (50.5 - lo) / (hi - lo)], [0.5, (30.0 - lo) / (hi - lo)], [0.5, 0.0]]
    )
    a = pol.actor.to_command(x, vector)[:, 1].numpy()
    np.testing.assert_allclose(a, [dyn.a_max_mps2, 0.5, dyn.a_min_mps2, dyn.a_min_mps2], atol=1e-5)
    # the parameterization is part of the checkpoint: a reload acts the same
    obs = _obs()
    pol.save(tmp_path / "sp.pt")
    loaded = load_policy(tmp_path / "sp.pt")
    assert loaded.model_config.speed_action == "setpoint"
    np.testing.assert_array_equal(loaded.act(obs), pol.act(obs))
    assert not np.allclose(_policy().act(obs), pol.act(obs))


def test_envelope_action_caps_the_target_speed_at_the_turn_envelope(tmp_path):
    from layered_atm.observations import V_REF_MPS

    pol = _policy(speed_action="envelope")
    assert pol.model_config.envelope_margin == 1.0
    dyn = DynamicsConfig.from_profile("paper")
    lo, hi = dyn.v_min_mps, dyn.v_max_mps
    vector = torch.zeros((4, pol.model_config.obs_dim))
    vector[:, 2] = 50.0 / V_REF_MPS  # 50 m/s, above v_min
    # envelopes: below v_min (clipped up to it), 55 m/s, 55 m/s, above v_max (clipped)
    envelope = torch.tensor([10.0, 55.0, 55.0, 1e10])
    x = torch.tensor([[0.5, 1.0], [0.5, 1.0], [0.5, 0.0], [0.5, 1.0]])
    a = pol.actor.to_command(x, vector, envelope)[:, 1].numpy()
    np.testing.assert_allclose(
        a, [dyn.a_min_mps2, dyn.a_max_mps2, dyn.a_min_mps2, dyn.a_max_mps2], atol=1e-5
    )
    x = torch.tensor([[0.5, 0.5]] * 4)
    a = pol.actor.to_command(x, vector, envelope)[:, 1].numpy()
    np.testing.assert_allclose(
        a,
        np.clip(0.5 * (np.array([lo, 55.0, 55.0, hi]) + lo) - 50.0, dyn.a_min_mps2, dyn.a_max_mps2),
        atol=1e-5,
    )
    with pytest.raises(ConfigError, match="turn envelope"):
        pol.actor.to_command(x, vector)
    # executed on a real observation the target never exceeds the envelope
    obs = _obs("combined", n=12, steps=60)
    cmd = pol.act(obs)
    v = obs.state[..., 3]
    cap = np.clip(obs.turn_envelope_mps, lo, hi)
    assert (
        cmd[..., 1][obs.active] <= np.clip(cap - v, dyn.a_min_mps2, None)[obs.active] + 1e-4
    ).all()
    pol.save(tmp_path / "env.pt")
    loaded = load_policy(tmp_path / "env.pt")
    assert loaded.model_config.speed_action == "envelope"
    np.testing.assert_array_equal(loaded.act(obs), pol.act(obs))


def test_unknown_speed_action_is_refused():
    with pytest.raises(
        ConfigError, match=r"^model.speed_action='throttle' is not allowed; choose one of"
    ):
        TrainConfig(model=ModelSettings(speed_action="throttle")).validate()


def _transformed(net: Network, angle: float, shift: tuple[float, float]) -> Network:
    c, s = math.cos(angle), math.sin(angle)

    def tf(p):
        return (c * p[0] - s * p[1] + shift[0], s * p[0] + c * p[1] + shift[1])

    cors = tuple(Corridor(k.id, tf(k.entry_km), tf(k.exit_km), k.width_km) for k in net.corridors)
    return Network(net.name + "_rot", cors, net.routes, net.route_names, net.goal_offset_km)


def test_rotation_translation_invariance():
    pol = _policy()
    base = load_network("merge")
    rot = _transformed(base, 1.1, (3.0, -2.0))
    sims = [BatchedCorridorSim(n, 6, 1, config=EnvConfig(), seed=3) for n in (base, rot)]
    obs = [s.reset(3) for s in sims]
    for _ in range(30):
        u = [pol.act(o) for o in obs]
        np.testing.assert_allclose(u[0], u[1], atol=2e-4)
        obs = [s.step(uu).obs for s, uu in zip(sims, u)]
    assert obs[0].active.any()


def test_reflection_symmetric_actor_is_exactly_equivariant_and_keeps_its_flag(tmp_path):
    """The mirrored observation gets the mirrored distribution (turn alpha and beta
    swapped, speed unchanged), so the mirrored command; the plain actor is not
    equivariant; the flag survives a checkpoint round trip and leaves the weights alone."""
    from layered_atm.observations import MIRROR_SIGN, NEIGHBOR_MIRROR_SIGN

    obs = _obs("combined", n=8)
    v = torch.as_tensor(obs.vector, dtype=torch.float32).flatten(0, 1)
    nb = torch.as_tensor(obs.neighbors, dtype=torch.float32).flatten(0, 1)
    m = torch.as_tensor(obs.neighbor_mask).flatten(0, 1)
    vm, nbm = v * torch.from_numpy(MIRROR_SIGN), nb * torch.from_numpy(NEIGHBOR_MIRROR_SIGN)
    plain = _policy(speed_action="setpoint").actor
    mc = ModelConfig.from_dict({**plain.mc.to_dict(), "reflection_symmetric": True})
    sym = Actor(mc)
    sym.load_state_dict(plain.state_dict())
    with torch.no_grad():
        d, dm = sym.dist(v, nb, m), sym.dist(vm, nbm, m)
        torch.testing.assert_close(dm.concentration1[:, 0], d.concentration0[:, 0])
        torch.testing.assert_close(dm.concentration0[:, 0], d.concentration1[:, 0])
        torch.testing.assert_close(dm.concentration1[:, 1], d.concentration1[:, 1])
        u, um = sym.deterministic(v, nb, m), sym.deterministic(vm, nbm, m)
        torch.testing.assert_close(um, u * torch.tensor([-1.0, 1.0]), atol=1e-6, rtol=1e-5)
        p, pm = plain.deterministic(v, nb, m), plain.deterministic(vm, nbm, m)
        assert not torch.allclose(pm, p * torch.tensor([-1.0, 1.0]), atol=1e-3)
    pol = MARLPolicy(sym, mc, {"model": {"speed_action": "setpoint", "reflection_symmetric": True}})
    pol.save(tmp_path / "sym.pt")
    back = load_policy(tmp_path / "sym.pt")
    assert back.model_config.reflection_symmetric is True
    np.testing.assert_array_equal(back.act(obs), pol.act(obs))
    assert set(sym.state_dict()) == set(plain.state_dict())
    with pytest.raises(ConfigError, match="reflection_symmetric"):
        ModelConfig.from_dict({**mc.to_dict(), "reflection_symmetric": "yes"})
    with pytest.raises(ConfigError, match="^model.reflection_symmetric=1 must be true or false"):
        TrainConfig(model=ModelSettings(reflection_symmetric=1)).validate()


@pytest.mark.parametrize("name, profile", [("default", "paper"), ("authors_code", "authors_code")])
def test_shipped_policies_load_for_their_profile(name, profile):
    pol = load_policy(name)
    assert isinstance(pol, MARLPolicy)
    assert pol.dynamics_profile == profile
    obs = _obs("single", n=5)
    u = pol.act(obs)
    dyn = DynamicsConfig.from_profile(profile)
    assert np.all(np.abs(u[..., 0]) <= dyn.omega_max_radps + 1e-12)
    assert np.all((u[..., 1] >= dyn.a_min_mps2 - 1e-12) & (u[..., 1] <= dyn.a_max_mps2 + 1e-12))
    assert np.isfinite(u).all()


def test_symmetrize_writes_the_same_weights_with_the_flag_and_its_source(tmp_path, capsys):
    from controllers.symmetrize import main

    src = tmp_path / "plain.pt"
    _policy(speed_action="setpoint").save(src)
    dst = tmp_path / "sym.pt"
    assert main([str(src), str(dst)]) == 0
    plain, sym = load_policy(src), load_policy(dst)
    assert sym.model_config.reflection_symmetric and not plain.model_config.reflection_symmetric
    assert sym.metrics["symmetrized_from"] == str(src)
    for k, v in plain.actor.state_dict().items():
        assert torch.equal(sym.actor.state_dict()[k], v)
    assert sym.train_config == plain.train_config
    assert main([str(tmp_path / "none.pt"), str(dst)]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize(
    "name, config",
    [
        ("default", "finetune_off_nominal.yaml"),
        ("default_nominal", "train_default.yaml"),
        ("authors_code", "train_authors_code.yaml"),
    ],
)
def test_shipped_policies_were_trained_by_the_shipped_configs(name, config):
    """The checkpoint records the config it was trained with: it must be the file that
    the docs give as the command's --config (reproducing the policy starts there). The
    shipped files are checkpoint format 1: their flat train config is converted on read."""
    from pathlib import Path

    from controllers.train_cli import load_train_config

    root = Path(__file__).resolve().parents[2]
    shipped = TrainConfig.from_dict(load_policy(name).train_config)
    assert shipped == load_train_config(root / "configs" / config)
