"""``eval --traffic``: recorded in run.json, trials.csv and summary.json, part of the run's
identity; folders written before the setting existed mean deterministic traffic."""

from __future__ import annotations

import csv
import json

import pytest
from exp_helpers import TINY, run_cli

from experiments import evaluate
from layered_atm.validation import ConfigError


def test_the_traffic_mode_is_recorded_and_stochastic_by_default(tiny_run, tmp_path):
    run = json.loads((tiny_run / "run.json").read_text())
    assert run["traffic"] == "stochastic"
    assert run["env_config"]["traffic"]["mode"] == "stochastic"
    assert json.loads((tiny_run / "summary.json").read_text())["traffic"] == "stochastic"
    rows = list(csv.DictReader((tiny_run / "trials.csv").open()))
    assert {r["traffic"] for r in rows} == {"stochastic"}
    assert rows[0]["min_separation_km"] != rows[1]["min_separation_km"]  # the trials differ
    out = tmp_path / "det"
    argv = [
        "eval",
        *TINY,
        "--filter",
        "none",
        "--traffic",
        "deterministic",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    assert run_cli(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["traffic"] == "deterministic"
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert {r["traffic"] for r in rows} == {"deterministic"}
    assert rows[0]["min_separation_km"] == rows[1]["min_separation_km"]  # one episode twice
    with pytest.raises(ConfigError, match="'traffic' must be one of"):
        evaluate.validate_summary({**summary, "traffic": "chaotic"})


def test_a_run_folder_from_before_the_traffic_setting_resumes_as_deterministic(tmp_path):
    out = tmp_path / "old"
    argv = [
        "eval",
        *TINY,
        "--filter",
        "none",
        "--traffic",
        "deterministic",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    assert run_cli(argv) == 0
    run = json.loads((out / "run.json").read_text())
    del run["traffic"], run["env_config"]["traffic"]
    (out / "run.json").write_text(json.dumps(run))
    for p in (out / "trials").glob("*.json"):
        res = json.loads(p.read_text())
        del res["spec"]["traffic"]
        p.write_text(json.dumps(res))
    assert run_cli(argv) == 0
    assert json.loads((out / "timing.json").read_text())["trials_run"] == 0
    # the default (stochastic) is another run: the folder is not reused for it
    assert run_cli([a for a in argv if a not in ("--traffic", "deterministic")]) == 2
