"""Typed configs: every TrainConfig / ModelConfig field, nested ones included, is checked
against its declared type and range before anything is trained or built, with one line
naming the field by its dotted path."""

from __future__ import annotations

import dataclasses
import re

import pytest
import torch

from controllers import MARLPolicy, load_policy
from controllers.model import Actor, ModelConfig
from controllers.train_cli import load_train_config
from controllers.train_config import TrainConfig
from layered_atm.validation import ConfigError

BAD_TRAIN = [
    # wrong scalar types: a word, a quoted number, a bool for a number, a float for an int
    ({"lr": "fast"}, "lr='fast' must be a number"),
    ({"gamma": "0.9"}, "gamma='0.9' must be a number"),
    ({"clip_coef": "x"}, "clip_coef='x' must be a number"),
    ({"seed": "3"}, "seed='3' must be an integer"),
    ({"num_envs": True}, "num_envs=True must be an integer"),
    ({"ent_coef": False}, "ent_coef=False must be a number"),
    ({"model": {"hidden": 64.0}}, "model.hidden=64.0 must be an integer"),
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
    ({"target_kl": 0.0}, "target_kl=0.0 must be > 0"),
    ({"seed": -1}, "seed=-1 must be >= 0"),
    ({"seed": 2**32}, "seed=4294967296 must be <= 4294967295"),
    ({"log_window_episodes": 0}, "log_window_episodes=0 must be >= 1"),
    ({"network": "merge"}, "network='merge' is not allowed; choose one of ['single']"),
    (
        {"num_envs": 3, "rollout_steps": 5},
        "num_envs * rollout_steps must be divisible by num_minibatches",
    ),
    ({"model": {"hidden": 1_000_000}}, "model.hidden=1000000 must be <= 4096"),
    ({"model": {"attn_layers": 17}}, "model.attn_layers=17 must be <= 16"),
    ({"model": {"embed": 33}}, "model.embed=33 must be divisible by attn_heads=2"),
    # the layers' own checks, named by their path
    ({"env": {"dynamics": {"dt_s": -1}}}, "env.dynamics.dt_s=-1 must be > 0"),
    ({"env": {"episode_s": -1}}, "env.episode_s=-1 must be > 0"),
    (
        {"env": {"single": {"spawn_gap_km_max": 0.1}}},
        "env.single.spawn_gap_km_max must be >= env.single.spawn_gap_km_min",
    ),
    ({"plain_single": {"slow_share": 2}}, "plain_single.slow_share=2 must lie in [0.0, 1.0]"),
    # mappings and pairs
    ({"env": {"single": 5}}, "env.single=5 must be a mapping of SingleCorridorRandomization"),
    ({"env": 5}, "env=5 must be a mapping of EnvConfig fields"),
    ({"plain_single": [1]}, "plain_single=[1] must be a mapping of SingleCorridorRandomization"),
    ({"plain_single": None}, "plain_single=None must be a mapping"),
    ({"curriculum": {"final": 5}}, "curriculum.final=5 must be a mapping of RewardWeights fields"),
    ({"env": {"single": {"goal_gate": 1}}}, "env.single.goal_gate=1 must be true or false"),
    ({"plain_single": {"slow_share": "0.1"}}, "plain_single.slow_share='0.1' must be a number"),
    ({"curriculum": {"final": {"goal": True}}}, "curriculum.final.goal=True must be a number"),
    ({"reward": {"lateral_cap": "x"}}, "reward.lateral_cap='x' must be a number"),
    ({"plain_single": {"gap": 1.0}}, "unknown plain_single field 'gap'"),
    (
        {"curriculum": {"separation_window": [0.1]}},
        "curriculum.separation_window=(0.1,) must be a list of 2 values",
    ),
    (
        {"curriculum": {"collision_window": [0.4, "x"]}},
        "curriculum.collision_window[1]='x' must be a number",
    ),
    ({"hidden": 16}, "unknown TrainConfig field 'hidden'"),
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


def _with(obj, path: list[str], value):  # noqa: ANN001, ANN202
    """``obj`` with the nested field at ``path`` set to ``value``."""
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})
    return dataclasses.replace(obj, **{path[0]: _with(getattr(obj, path[0]), path[1:], value)})


def _leaf_paths(obj, prefix: tuple[str, ...] = ()):  # noqa: ANN001, ANN202
    """The dotted paths of every field of the dataclass ``obj`` and of its groups."""
    for f in dataclasses.fields(obj):
        path = (*prefix, f.name)
        yield path
        if dataclasses.is_dataclass(getattr(obj, f.name)):
            yield from _leaf_paths(getattr(obj, f.name), path)


def test_every_train_and_model_config_field_is_type_checked():
    for base in (TrainConfig(), ModelConfig()):
        paths = list(_leaf_paths(base))
        assert len(paths) > (90 if isinstance(base, TrainConfig) else 14)
        for path in paths:
            name = ".".join(path)
            with pytest.raises(ConfigError, match=rf"^{re.escape(name)}=<odd> must be "):
                _with(base, list(path), _Odd()).validate()


def test_legitimate_values_pass():
    cfg = TrainConfig.from_dict(
        {
            "lr": 1,
            "target_kl": None,
            "vf_coef": 0,
            "ent_coef": 0.0,
            "curriculum": {"separation_window": [0, 1], "final": {"goal": 30}},
            "env": {"single": {"goal_gate": True}},
            "plain_single": {},
        }
    )
    assert cfg.lr == 1 and cfg.curriculum.separation_window == (0, 1)
    assert cfg.env.single.goal_gate is True
    assert cfg.env.single.initial_speed_kt_max == 175.0  # the other dense defaults kept
    cfg.validate()
    TrainConfig(target_kl=0.01).validate()


@pytest.mark.parametrize(
    "text, message",
    [
        ("lr: fast\n", "lr='fast' must be a number"),
        ('gamma: "0.9"\n', "gamma='0.9' must be a number"),
        ("env: {single: 5}\n", "env.single=5 must be a mapping"),
        ("env: {dynamics: {dt_s: 0}}\n", "env.dynamics.dt_s=0 must be > 0"),
        ("total_steps: 4e6\n", "total_steps='4e6' must be an integer"),  # YAML 1.1: a string
        ("max_grad_norm: .nan\n", "max_grad_norm=nan must be finite"),
    ],
)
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
    ({"hidden": 1_000_000}, "hidden=1000000 must be <= 4096"),
    ({"embed": 8192}, "embed=8192 must be <= 4096"),
    ({"attn_heads": 128}, "attn_heads=128 must be <= 64"),
    ({"attn_layers": -1}, "attn_layers=-1 must be >= 0"),
    ({"embed": 31}, "embed=31 must be divisible by attn_heads=2"),
    ({"activation": 5}, "activation=5 must be a string"),
    ({"activation": "sigmoid"}, "activation='sigmoid' is not allowed"),
    ({"action_low": "x"}, "action_low='x' must be a list"),
    ({"action_low": [0.1]}, "action_low=(0.1,) must be a list of 2 values"),
    ({"action_low": ["x", -1.0]}, "action_low[0]='x' must be a number"),
    ({"action_low": [0.1, -1.0]}, "action_low=[0.1, -1.0] must lie below action_high"),
    ({"speed_gain": float("nan")}, "speed_gain=nan must be finite"),
    ({"obs_dim": 21}, "obs_dim=21 is not allowed; choose one of [20]"),
    ({"neighbor_dim": 4}, "neighbor_dim=4 is not allowed; choose one of [5]"),
    ({"reflection_symmetric": "yes"}, "reflection_symmetric='yes' must be true or false"),
    ({"width": 3}, "unknown ModelConfig field 'width'"),
]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "good.pt"
    tc = TrainConfig.from_dict({"model": {"hidden": 16, "embed": 8}})
    mc = tc.model_config
    MARLPolicy(Actor(mc), mc, tc.to_dict()).save(path)
    return torch.load(path, weights_only=True)


@pytest.mark.parametrize("change, message", BAD_MODEL)
def test_checkpoint_with_a_bad_model_config_is_refused_before_building(
    tmp_path, monkeypatch, checkpoint, change, message
):
    path = tmp_path / "bad.pt"
    torch.save({**checkpoint, "model_config": {**checkpoint["model_config"], **change}}, path)

    def no_network(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("a network was built from an invalid model_config")

    monkeypatch.setattr(torch.nn, "Linear", no_network)
    with pytest.raises(ConfigError, match=re.escape(message)) as exc:
        load_policy(path)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"PK\x03\x04 truncated", "is corrupt or not a checkpoint"),
        ([1, 2, 3], "is not a layered-atm policy file"),
        ("state_dict", "lacks 'state_dict'"),
        ("model_config", "lacks 'model_config'"),
        ({"metrics": [1]}, "'metrics' must be a mapping"),
        ({"model_config": [1]}, "lacks 'model_config'"),
        ({"state_dict": {"encoder.ego.0.weight": 5}}, "weights do not match"),
        ({"format_version": 3}, "has format_version 3; this code reads [1, 2]"),
        ({"train_config": [1]}, "lacks 'train_config'"),
        (
            {"train_config": {"env": {"dynamics": {"profile": "fast"}}}},
            "has an invalid train_config: env.dynamics.profile='fast' is not allowed",
        ),
        ({"train_config": {"env": 5}}, "has an invalid train_config: env.dynamics.profile=None"),
    ],
)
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
