"""Typed configs: every TrainConfig / ModelConfig field is checked against its declared
type and range before anything is trained or built, with one line naming the field."""

from __future__ import annotations

import dataclasses
import re

import pytest
import torch

from controllers.mappo import Actor, ModelConfig, TrainConfig
from controllers.policy import MARLPolicy, load_policy
from controllers.train_cli import load_train_config
from layered_atm.validation import ConfigError

BAD_TRAIN = [
    # wrong scalar types: a word, a quoted number, a bool for a number, a float for an int
    ({"lr": "fast"}, "lr='fast' must be a number"),
    ({"gamma": "0.9"}, "gamma='0.9' must be a number"),
    ({"clip_coef": "x"}, "clip_coef='x' must be a number"),
    ({"seed": "3"}, "seed='3' must be an integer"),
    ({"num_envs": True}, "num_envs=True must be an integer"),
    ({"ent_coef": False}, "ent_coef=False must be a number"),
    ({"hidden": 64.0}, "hidden=64.0 must be an integer"),
    ({"anneal_lr": 1}, "anneal_lr=1 must be true or false"),
    ({"device": 5}, "device=5 must be a string"),
    ({"target_kl": "x"}, "target_kl='x' must be a number or null"),
    # not finite
    ({"lr": float("nan")}, "lr=nan must be finite"),
    ({"vf_coef": float("inf")}, "vf_coef=inf must be finite"),
    # out of range
    ({"lr": -1e-3}, "lr=-0.001 must be > 0"),
    ({"vf_coef": -0.5}, "vf_coef=-0.5 must be >= 0"),
    ({"ent_coef": -0.01}, "ent_coef=-0.01 must be >= 0"),
    ({"max_grad_norm": 0.0}, "max_grad_norm=0.0 must be > 0"),
    ({"clip_coef": 0}, "clip_coef=0 must be > 0"),
    ({"target_kl": 0.0}, "target_kl=0.0 must be > 0 or null"),
    ({"seed": -1}, r"seed=-1 must lie in [0, 2**32 - 1]"),
    ({"log_window_episodes": 0}, "log_window_episodes=0 must be an integer >= 1"),
    ({"hidden": 1_000_000}, "hidden=1000000 must be an integer in [1, 4096]"),
    ({"attn_layers": 17}, "attn_layers=17 must be an integer in [0, 16]"),
    # mappings and pairs
    ({"single": 5}, "single=5 must be a mapping of SingleCorridorRandomization fields"),
    ({"plain_single": [1]}, "plain_single=[1] must be a mapping of SingleCorridorRandomization"),
    ({"plain_single": None}, "plain_single=None must be a mapping"),
    ({"reward_weights": 5}, "reward_weights=5 must be a mapping of RewardWeights fields"),
    ({"single": {"goal_gate": 1}}, "single.goal_gate=1 must be true or false"),
    ({"plain_single": {"slow_share": "0.1"}}, "plain_single.slow_share='0.1' must be a number"),
    ({"reward_weights": {"goal": True}}, "reward_weights.goal=True must be a number"),
    ({"plain_single": {"gap": 1.0}}, "unknown plain_single fields ['gap']"),
    ({"separation_window": [0.1]}, "separation_window=[0.1] must be a list of 2 values"),
    ({"collision_window": [0.4, "x"]}, "collision_window[1]='x' must be a number"),
]


@pytest.mark.parametrize("data, message", BAD_TRAIN)
def test_bad_train_config_values_are_named_on_one_line(data, message):
    with pytest.raises(ConfigError, match=re.escape(message)) as exc:
        TrainConfig.from_dict(data)
    assert "\n" not in str(exc.value)


class _Odd:
    """A value of no declared type."""

    def __repr__(self) -> str:
        return "<odd>"


def test_every_train_and_model_config_field_is_type_checked():
    for cls in (TrainConfig, ModelConfig):
        for f in dataclasses.fields(cls):
            with pytest.raises(ConfigError, match=rf"^{f.name}=<odd> must be "):
                cls(**{f.name: _Odd()}).validate()


def test_legitimate_values_pass():
    cfg = TrainConfig.from_dict({"lr": 1, "target_kl": None, "vf_coef": 0, "ent_coef": 0.0,
                                 "separation_window": [0, 1], "reward_weights": {"goal": 30},
                                 "single": {"goal_gate": True}, "plain_single": {}})
    assert cfg.lr == 1 and cfg.separation_window == (0, 1) and cfg.single["goal_gate"] is True
    assert cfg.single["initial_speed_kt_max"] == 175.0  # the other dense defaults kept
    cfg.validate()
    TrainConfig(target_kl=0.01).validate()


@pytest.mark.parametrize("text, message", [
    ("lr: fast\n", "lr='fast' must be a number"),
    ('gamma: "0.9"\n', "gamma='0.9' must be a number"),
    ("single: 5\n", "single=5 must be a mapping"),
    ("total_steps: 4e6\n", "total_steps='4e6' must be an integer"),  # YAML 1.1: a string
    ("max_grad_norm: .nan\n", "max_grad_norm=nan must be finite"),
])
def test_cli_refuses_a_bad_config_with_one_line_before_training(tmp_path, capsys, text, message):
    from experiments.cli import main

    p = tmp_path / "bad.yaml"
    p.write_text(text)
    out = tmp_path / "x"
    with pytest.raises(SystemExit) as e:
        main(["train", "--config", str(p), "--out", str(out), "--no-progress"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert message in err and str(p) in err
    assert not out.exists()  # nothing started
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_train_config(p)


BAD_MODEL = [
    ({"hidden": "64"}, "hidden='64' must be an integer"),
    ({"hidden": 1e6}, "hidden=1000000.0 must be an integer"),
    ({"hidden": 1_000_000}, "hidden=1000000 must be an integer in [1, 4096]"),
    ({"embed": 8192}, "embed=8192 must be an integer in [1, 4096]"),
    ({"attn_heads": 128}, "attn_heads=128 must be an integer in [1, 64]"),
    ({"attn_layers": -1}, "attn_layers=-1 must be an integer in [0, 16]"),
    ({"activation": 5}, "activation=5 must be a string"),
    ({"activation": "sigmoid"}, "activation='sigmoid' is not allowed"),
    ({"action_low": "x"}, "action_low='x' must be a list of 2 values"),
    ({"action_low": ["x", -1.0]}, "action_low[0]='x' must be a number"),
    ({"action_low": [0.1, -1.0]}, "action_low=[0.1, -1.0] must lie below action_high"),
    ({"speed_gain": float("nan")}, "speed_gain=nan must be finite"),
    ({"obs_dim": 21}, "obs_dim=21 must be 20"),
    ({"neighbor_dim": 4}, "neighbor_dim=4 must be 5"),
    ({"reflection_symmetric": "yes"}, "reflection_symmetric='yes' must be true or false"),
    ({"width": 3}, "unknown ModelConfig fields ['width']"),
]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "good.pt"
    tc = TrainConfig(hidden=16, embed=8)
    mc = ModelConfig.from_train_config(tc)
    MARLPolicy(Actor(mc), mc, tc).save(path)
    return torch.load(path, weights_only=True)


@pytest.mark.parametrize("change, message", BAD_MODEL)
def test_checkpoint_with_a_bad_model_config_is_refused_before_building(
        tmp_path, monkeypatch, checkpoint, change, message):
    path = tmp_path / "bad.pt"
    torch.save({**checkpoint, "model_config": {**checkpoint["model_config"], **change}}, path)

    def no_network(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("a network was built from an invalid model_config")

    monkeypatch.setattr(torch.nn, "Linear", no_network)
    with pytest.raises(ConfigError, match=re.escape(message)) as exc:
        load_policy(path)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


@pytest.mark.parametrize("content, message", [
    (b"PK\x03\x04 truncated", "is corrupt or not a checkpoint"),
    ([1, 2, 3], "is not a layered-atm policy file"),
    ("state_dict", "lacks 'state_dict'"),
    ("model_config", "lacks 'model_config'"),
    ({"metrics": [1]}, "'metrics' must be a mapping"),
    ({"model_config": [1]}, "lacks 'model_config'"),
    ({"state_dict": {"encoder.ego.0.weight": 5}}, "weights do not match"),
])
def test_damaged_checkpoint_files_name_the_file(tmp_path, checkpoint, content, message):
    path = tmp_path / "damaged.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):  # a key left out
        torch.save({k: v for k, v in checkpoint.items() if k != content}, path)
    elif isinstance(content, dict):
        torch.save({**checkpoint, **content}, path)
    else:
        torch.save(content, path)
    with pytest.raises(ConfigError, match=re.escape(message)) as exc:
        load_policy(path)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)
