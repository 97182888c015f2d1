"""Checkpoint format: version 2 written with the nested train config, version 1 (flat)
converted on read, and executing a policy imports no training code."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import torch

from controllers import MARLPolicy, load_policy
from controllers.checkpoint import (
    CHECKPOINT_DIR,
    CHECKPOINT_FORMAT_VERSION,
    SHIPPED,
    V1_TRAIN_CONFIG_PATHS,
    as_trained,
    nested_train_config,
    trained_dynamics_profile,
)
from controllers.model import Actor
from controllers.train_config import TrainConfig

TRAINING_MODULES = (
    "controllers.train",
    "controllers.train_config",
    "controllers.training_env",
    "controllers.behaviour_cloning",
    "controllers.held_out",
    "controllers.train_state",
)


def test_executing_a_shipped_policy_imports_no_training_module():
    code = (
        "import sys\n"
        "from controllers import load_policy\n"
        "from layered_atm import BatchedCorridorSim, EnvConfig, load_network\n"
        "obs = BatchedCorridorSim(load_network('merge'), 4, 1, config=EnvConfig(), seed=0)"
        ".reset(0)\n"
        "assert load_policy('default').act(obs).shape == (1, 4, 2)\n"
        f"print(sorted(m for m in {TRAINING_MODULES!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_the_shipped_version_1_files_convert_to_the_nested_layout():
    raws = {name: torch.load(CHECKPOINT_DIR / f, weights_only=True) for name, f in SHIPPED.items()}
    version_1 = {name: raw for name, raw in raws.items() if raw["format_version"] == 1}
    assert set(version_1) == {"default_nominal", "authors_code"}
    assert raws["default"]["format_version"] == CHECKPOINT_FORMAT_VERSION
    for name, raw in version_1.items():
        flat = raw["train_config"]
        top = {f.name for f in dataclasses.fields(TrainConfig)}
        assert set(flat) <= top | set(V1_TRAIN_CONFIG_PATHS)  # every flat key has a place
        cfg = TrainConfig.from_dict(nested_train_config(flat))
        assert (
            cfg.env.dynamics.profile
            == flat["dynamics_profile"]
            == load_policy(name).dynamics_profile
        )
        assert cfg.curriculum.final.time_penalty == flat["time_penalty"]
        assert cfg.curriculum.final.lateral == flat["lateral_penalty"]
        assert cfg.reward.lateral_cap == flat["lateral_cap"]
        assert cfg.model.speed_action == flat["speed_action"]
        assert cfg.env.single == dataclasses.replace(cfg.env.single, **flat["single"])


def test_nested_train_config_moves_each_key_and_merges_the_weights():
    flat = {
        "seed": 4,
        "reward_weights": {"goal": 40.0},
        "time_penalty": 0.5,
        "dynamics_profile": "authors_code",
        "hidden": 16,
    }
    nested = nested_train_config(flat)
    assert nested == {
        "seed": 4,
        "curriculum": {"final": {"goal": 40.0, "time_penalty": 0.5}},
        "env": {"dynamics": {"profile": "authors_code"}},
        "model": {"hidden": 16},
    }
    assert flat["reward_weights"] == {"goal": 40.0}  # the input is left alone
    assert nested_train_config({"time_penalty": 0.5, "reward_weights": {"goal": 40.0}}) == {
        "curriculum": {"final": {"time_penalty": 0.5, "goal": 40.0}}
    }


def test_a_saved_policy_is_version_2_with_the_nested_train_config(tmp_path):
    cfg = TrainConfig.from_dict(
        {"env": {"dynamics": {"profile": "authors_code"}}, "model": {"hidden": 16, "embed": 8}}
    )
    mc = cfg.model_config
    MARLPolicy(Actor(mc), mc, cfg.to_dict()).save(tmp_path / "p.pt")
    raw = torch.load(tmp_path / "p.pt", weights_only=True)
    assert raw["format_version"] == CHECKPOINT_FORMAT_VERSION == 2
    assert raw["train_config"] == cfg.to_dict()
    pol = load_policy(tmp_path / "p.pt")
    assert pol.dynamics_profile == "authors_code"
    assert TrainConfig.from_dict(pol.train_config) == cfg
    # without a training config: an empty one, every setting its default
    MARLPolicy(Actor(mc), mc).save(tmp_path / "bare.pt")
    assert load_policy(tmp_path / "bare.pt").train_config == {}
    assert trained_dynamics_profile({}) == "paper"


def test_a_training_world_written_before_the_intent_broadcast_reads_as_without_it():
    """An off-nominal ``actuation`` without ``broadcast_intent`` trained with the neighbours
    predicted in straight flight; a config that has the field keeps it."""
    old = TrainConfig().to_dict()
    del old["off_nominal"]["actuation"]["broadcast_intent"]
    read = TrainConfig.from_dict(as_trained(old))
    assert read.off_nominal.actuation.broadcast_intent is False
    assert "broadcast_intent" not in old["off_nominal"]["actuation"]  # not changed in place
    new = TrainConfig().to_dict()
    assert TrainConfig.from_dict(as_trained(new)) == TrainConfig()
