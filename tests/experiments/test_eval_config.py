"""EvalConfig: the one description of an evaluation, parsed by the CLI and derived by
``reproduce`` and the ablations."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from experiments import evaluate, reproduce
from experiments.ablations import common
from experiments.eval_config import FLAGS, EvalConfig, add_eval_arguments
from layered_atm.validation import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def eval_config(argv: list[str]) -> EvalConfig:
    p = argparse.ArgumentParser()
    evaluate.add_arguments(p)
    return EvalConfig.from_namespace(p.parse_args(argv))


def test_every_field_has_one_flag():
    names = {f.name for f in dataclasses.fields(EvalConfig)}
    assert names - {"progress"} == set(FLAGS)
    p = argparse.ArgumentParser()
    add_eval_arguments(p, required=("scenario", "out"))
    ns = p.parse_args(["--scenario", "merge", "--out", "x"])
    assert EvalConfig.from_namespace(ns) == EvalConfig(scenario="merge", out="x")


def test_cli_flags_parse_into_the_config():
    cfg = eval_config(
        [
            "--scenario",
            "merge",
            "--agents",
            "10",
            "20",
            "--trials",
            "3",
            "--filter",
            "none",
            "--heterogeneous",
            "0.3",
            "--seed",
            "7",
            "--no-progress",
            "--out",
            "o",
        ]
    )
    assert cfg == EvalConfig(
        scenario="merge",
        out="o",
        agents=(10, 20),
        trials=3,
        filter="none",
        heterogeneous=0.3,
        seed=7,
        progress=False,
    )


def test_reproduce_runs_are_the_eval_runs_of_the_same_flags(tmp_path):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    reproduce.add_parser(sub)
    args = p.parse_args(["reproduce", "--quick", "--seed", "3", "--out", str(tmp_path)])
    base = reproduce.base_config(args)
    got = reproduce.run_config(base, args, "split_merge", "het", "none")
    want = eval_config(
        [
            "--scenario",
            "split_merge",
            "--agents",
            "10",
            "20",
            "--trials",
            "2",
            "--filter",
            "none",
            "--heterogeneous",
            "0.3",
            "--seed",
            "3",
            "--spawn-lookahead-s",
            "0",
            "--out",
            str(tmp_path / "split_merge_het_none"),
        ]
    )
    assert got == want  # the paper's spawn rule: the distance check alone


def test_ablation_arms_share_everything_but_the_ablated_setting():
    p = common.base_parser("x", "doc", ("controller",))
    args = p.parse_args(["--agents", "10", "--seed", "4", "--controller", "rule"])
    base = common.base_config(args)
    assert base == EvalConfig(
        scenario="merge", out="runs/ablations/x", agents=(10,), trials=5, seed=4, controller="rule"
    )


@pytest.mark.parametrize(
    "change, message",
    [
        ({"trials": 0}, "--trials 0 must be >= 1"),
        ({"seed": -1}, "--seed -1 must be >= 0"),
        ({"filter": "qp"}, "--filter 'qp' is not allowed; choose one of ['cbf', 'mvp', 'none']"),
        ({"nmac_km": 0.0}, "--nmac-km 0.0 must be > 0"),
        ({"agents": (10, 10)}, "--agents [10, 10]: repeated aircraft count"),
        ({"filter": "none", "filter_walls": True}, "--filter-walls needs --filter cbf"),
        ({"filter": "mvp", "filter_walls": True}, "needs --filter cbf (got --filter mvp)"),
        ({"heterogeneous": 1.5}, "--heterogeneous 1.5 must be an integer"),
        ({"merge_gap_km": 0.2}, "--merge-gap-km is a parameter of --flow adaptive"),
        ({"flow": "adaptive", "merge_gap_km": -0.1}, "--merge-gap-km -0.1 must be >= 0"),
        ({"flow": "adaptive", "merge_spacing_km": 0.0}, "--merge-spacing-km 0.0 must be > 0"),
        (
            {"flow": "adaptive", "merge_angle_free_deg": 190.0},
            "--merge-angle-free-deg 190.0 must be <= 180",
        ),
        ({"spawn_lookahead_s": -1.0}, "--spawn-lookahead-s -1.0 must be >= 0"),
        ({"filter": "none", "evasion": "predictive"}, "--evasion predictive needs --filter cbf"),
        ({"evasion": "sideways"}, "--evasion"),
        ({"filter": "mvp", "evade_trigger": "safe_set"}, "--evade-trigger safe_set needs --filter"),
        ({"evade_trigger": "never"}, "--evade-trigger"),
        (
            {"spawn": "queue", "spawn_lookahead_s": 20.0},
            "--spawn-lookahead-s 20 needs --spawn metered",
        ),
    ],
)
def test_bad_values_name_the_flag(change, message):
    with pytest.raises(ConfigError) as exc:
        dataclasses.replace(EvalConfig(scenario="merge", out="o"), **change).checked()
    assert message in str(exc.value)


def test_no_hand_made_namespaces_in_the_harness():
    for path in (ROOT / "experiments").rglob("*.py"):
        assert "argparse.Namespace(" not in path.read_text(), path


def test_the_evasion_choices_are_the_filters():
    from experiments.eval_config import EVADE_TRIGGERS, EVASIONS
    from safety.cbf_filter import EVADE_TRIGGERS as FILTER_TRIGGERS
    from safety.cbf_filter import EVASIONS as FILTER_EVASIONS

    assert EVASIONS == FILTER_EVASIONS and EVADE_TRIGGERS == FILTER_TRIGGERS
