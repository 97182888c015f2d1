"""``layered-atm capacity`` and the flow layer in ``eval`` and ``report``."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from exp_helpers import TINY, run_cli

from experiments.capacity import saturation
from layered_atm.config import SPAWN_LOOKAHEAD_S
from layered_atm.flow import FlowConfig
from layered_atm.validation import ConfigError

CAPACITY = [
    "capacity",
    "--scenario",
    "merge",
    "--rates",
    "12",
    "4",
    "--agents",
    "4",
    "--trials",
    "1",
    "--episode-s",
    "150",
    "--controller",
    "rule",
    "--filter",
    "none",
    "--flow",
    "adaptive",
    "--workers",
    "1",
    "--no-progress",
]


def test_capacity_writes_its_curve_and_resumes(tmp_path, capsys):
    out = tmp_path / "cap"
    assert run_cli([*CAPACITY, "--out", str(out)]) == 0
    for name in ("capacity.json", "capacity.csv", "capacity.png", "run.json"):
        assert (out / name).is_file()
    curve = json.loads((out / "capacity.json").read_text())
    rows = curve["rows"]
    assert [r["rate_per_min"] for r in rows] == [4.0, 12.0]
    assert [r["metering_interval_s"] for r in rows] == [30.0, 10.0]  # 2 entry points
    assert curve["settings"]["flow"] == "adaptive"
    assert all(r["throughput_per_min"] > 0 and r["entry_delay_mean_s"] >= 0 for r in rows)
    assert curve["saturation"]["capacity_per_min"] == max(r["throughput_per_min"] for r in rows)
    with open(out / "capacity.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 2
    trial = out / "rate_4" / "trials" / "N004_t0000.json"
    stamp = trial.stat().st_mtime_ns
    capsys.readouterr()
    assert run_cli([*CAPACITY, "--rates", "4", "12", "6", "--out", str(out)]) == 0
    assert trial.stat().st_mtime_ns == stamp
    assert "resuming: 2 of 3 trials" in capsys.readouterr().out
    assert run_cli(["report", str(out), "--format", "md", "--out", str(tmp_path / "r")]) == 0
    text = (tmp_path / "r.md").read_text()
    assert "Capacity curves" in text and "capacity.png" in text


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["--rates", "0"], "--rates"),
        (["--rates", "5", "5"], "--rates"),
        (["--agents", "1"], "--agents"),
        (["--trials", "0"], "--trials"),
        (["--scenario", "single"], "--scenario"),
    ],
)
def test_capacity_bad_input_exits_2_naming_the_flag(tmp_path, capsys, argv, flag):
    out = tmp_path / "bad"
    assert run_cli([*CAPACITY, *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0]
    assert not out.exists()


def test_adaptive_parameters_reach_the_trials_and_are_recorded(tmp_path):
    from experiments.trials import TrialSpec, env_config

    out = tmp_path / "gap"
    argv = [*CAPACITY, "--rates", "4", "--merge-gap-km", "0.15", "--merge-spacing-km", "0.12"]
    argv += ["--merge-angle-free-deg", "80"]
    assert run_cli([*argv, "--out", str(out)]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["flow_parameters"] == {
        "merge_gap_km": 0.15,
        "merge_spacing_km": 0.12,
        "merge_angle_free_deg": 80.0,
    }
    assert run["env_config"]["flow"]["merge_gap_km"] == 0.15
    res = json.loads((out / "rate_4" / "trials" / "N004_t0000.json").read_text())
    flow = env_config(TrialSpec(**res["spec"])).flow
    got = (flow.mode, flow.merge_gap_km, flow.merge_spacing_km, flow.merge_angle_free_deg)
    assert got == ("adaptive", 0.15, 0.12, 80.0)
    curve = json.loads((out / "capacity.json").read_text())
    assert curve["settings"]["flow_parameters"]["merge_gap_km"] == 0.15
    # another parameter is another run: the folder is not mixed
    assert run_cli([*CAPACITY, "--rates", "4", "--out", str(out)]) == 2


def test_an_adaptive_parameter_changes_the_releases(tmp_path):
    from controllers import RuleBasedController
    from experiments.trials import TrialSpec, env_config
    from layered_atm import Stack
    from layered_atm.network import load_network
    from layered_atm.rollout import run_episode

    net = load_network("merge")
    spec = dict(scenario="merge", agents=12, trial=0, seed=3, flow="adaptive", episode_s=400.0)
    spec["metering_interval_s"] = 6.0
    spawn = {}
    for gap in (None, 1.5):
        cfg = env_config(TrialSpec(**spec, merge_gap_km=gap))
        rec, _ = run_episode(net, Stack(RuleBasedController(cfg.dynamics)), 12, config=cfg, seed=3)
        spawn[gap] = np.where(rec.spawn_step >= 0, rec.spawn_step, rec.num_steps)
    # a wider merge gap holds releases longer
    assert spawn[1.5].sum() > spawn[None].sum()


def test_report_keeps_runs_of_other_adaptive_parameters_apart(tmp_path):
    base = ["eval", *TINY, "--filter", "none", "--flow", "adaptive", "--workers", "1"]
    assert run_cli([*base, "--out", str(tmp_path / "runs" / "a")]) == 0
    argv = [*base, "--merge-gap-km", "0.15", "--out", str(tmp_path / "runs" / "b")]
    assert run_cli(argv) == 0
    out = tmp_path / "r"
    assert run_cli(["report", str(tmp_path / "runs"), "--format", "md", "--out", str(out)]) == 0
    text = (tmp_path / "r.md").read_text()
    assert "adaptive flow" in text and "adaptive (merge_gap_km 0.15) flow" in text


def test_bad_flow_flag_exits_2(tmp_path, capsys):
    assert run_cli(["eval", *TINY, "--flow", "greedy", "--out", str(tmp_path / "x")]) == 2
    assert "--flow" in capsys.readouterr().err


def test_saturation_marks_the_peak_and_the_first_loss_of_separation():
    rows = [
        {"rate_per_min": 2.0, "throughput_per_min": 2.0, "min_separation_km": 0.3},
        {"rate_per_min": 4.0, "throughput_per_min": 3.5, "min_separation_km": 0.14},
        {"rate_per_min": 8.0, "throughput_per_min": 3.2, "min_separation_km": 0.1},
    ]
    sat = saturation(rows, 0.15)
    assert sat["peak_rate_per_min"] == 4.0 and sat["capacity_per_min"] == 3.5
    assert sat["first_loss_of_separation_rate_per_min"] == 4.0


def test_eval_records_the_flow_layer_and_entry_delays(tmp_path):
    out = tmp_path / "flow"
    argv = ["eval", *TINY, "--flow", "scheduled", "--workers", "1", "--out", str(out)]
    assert run_cli(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flow"] == "scheduled" and summary["version"] == 3
    for key in ("entry_delay_mean_s", "entry_delay_max_s", "throughput_steady_per_min"):
        assert summary["results"]["3"][key]["n"] >= 1
    with open(out / "trials.csv") as fh:
        assert {r["flow"] for r in csv.DictReader(fh)} == {"scheduled"}


def test_a_run_folder_from_before_the_flow_layer_resumes(tmp_path):
    out = tmp_path / "old"
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out)]
    assert run_cli(argv) == 0
    run = json.loads((out / "run.json").read_text())
    run.pop("flow")
    run.pop("flow_parameters")
    (out / "run.json").write_text(json.dumps(run))
    for p in (out / "trials").glob("*.json"):
        res = json.loads(p.read_text())
        res["spec"].pop("flow")
        res["spec"].pop("metering_interval_s")
        p.write_text(json.dumps(res))
    assert run_cli(argv) == 0
    assert json.loads((out / "timing.json").read_text())["trials_run"] == 0
    assert run_cli([*argv[:-2], "--flow", "adaptive", "--out", str(out)]) == 2


def test_the_curve_title_names_a_spawn_look_ahead():
    from experiments.capacity import format_curve

    settings = dict(
        network="merge",
        controller="rule",
        filter="none",
        flow="fixed",
        agents_per_episode=40,
        dynamics="paper",
        traffic="stochastic",
        trials=3,
    )
    sat = dict(capacity_per_min=None, peak_rate_per_min=None)
    sat["first_loss_of_separation_rate_per_min"] = None
    default = {**settings, "spawn_lookahead_s": SPAWN_LOOKAHEAD_S}
    title = format_curve({"settings": default, "rows": [], "saturation": sat}).splitlines()[0]
    assert "look-ahead" not in title
    curve = {"settings": {**settings, "spawn_lookahead_s": 20.0}, "rows": [], "saturation": sat}
    assert "flow fixed, spawn look-ahead 20 s, 40 aircraft" in format_curve(curve)
    # settings written before the field: the distance check alone
    old = {"settings": settings, "rows": [], "saturation": sat}
    assert "flow fixed, spawn look-ahead 0 s, 40 aircraft" in format_curve(old)


@pytest.mark.parametrize(
    ("controller", "flags", "expected"),
    [
        ("rule", [], {}),
        ("marl", [], {"merge_gap_km": 0.05, "merge_spacing_km": 0.1, "merge_angle_free_deg": 90}),
        (
            "marl",
            ["--merge-gap-km", "0.2"],
            {"merge_gap_km": 0.2, "merge_spacing_km": 0.1, "merge_angle_free_deg": 90},
        ),
    ],
)
def test_each_controller_flies_its_admission_unless_the_run_sets_it(controller, flags, expected):
    from experiments import evaluate
    from experiments.cli import build_parser
    from experiments.eval_config import EvalConfig
    from experiments.trials import env_config

    argv = ["eval", "--scenario", "merge", "--agents", "4", "--controller", controller]
    args = build_parser().parse_args([*argv, "--flow", "adaptive", *flags, "--out", "unused"])
    cfg = EvalConfig.from_namespace(args)
    specs, run = evaluate.plan_specs(cfg)
    assert run["flow_parameters"] == expected
    flow = env_config(specs[0]).flow
    assert flow == FlowConfig.adaptive_for(controller, **expected)
    assert (flow.merge_gap_km, flow.merge_spacing_km, flow.merge_angle_free_deg) == (
        expected.get("merge_gap_km", FlowConfig().merge_gap_km),
        expected.get("merge_spacing_km", FlowConfig().merge_spacing_km),
        expected.get("merge_angle_free_deg", FlowConfig().merge_angle_free_deg),
    )


def test_an_unknown_controller_has_no_admission():
    with pytest.raises(ConfigError, match=r"controller='greedy' is not allowed.*'marl'"):
        FlowConfig.adaptive_for("greedy")
