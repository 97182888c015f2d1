"""``eval`` in the off-nominal world: the flags reach the simulator, are recorded in
run.json, trials.csv and summary.json, shown by the table and ``report``; bad values exit 2
naming the flag."""

from __future__ import annotations

import csv
import dataclasses
import json

import pytest
from exp_helpers import TINY, run_cli

from experiments.eval_config import OFF_NOMINAL_FIELDS, EvalConfig, off_nominal_parts

FLAGS = [
    "--noise-m",
    "30",
    "--track-window-s",
    "3",
    "--dropout",
    "0.2",
    "--coast-s",
    "4",
    "--command-delay-s",
    "2",
    "--wind-kt",
    "10",
    "--gust-kt",
    "2",
    "--noncoop",
    "1",
    "--noncoop-mode",
    "straight",
    "--noncoop-declared",
]


def test_off_nominal_flags_are_recorded_and_reported(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out), *FLAGS]
    assert run_cli(argv) == 0
    table = capsys.readouterr().out
    assert (
        "off-nominal: traffic noise 30 m, tracked over 3 s, dropout 20%, filter coasts up to 4 s, "
        "commands 2 s late" in table
    )
    assert "1 non-cooperative (straight, flagged)" in table
    assert "cooperative | non-cooperative" in table
    run = json.loads((out / "run.json").read_text())
    assert run["off_nominal"]["noise_m"] == 30.0 and run["off_nominal"]["noncoop"] == 1
    env = run["env_config"]
    assert env["perception"]["position_noise_m"] == 30.0
    assert env["perception"]["track_window_s"] == 3.0
    assert env["perception"]["coast_s"] == 4.0
    assert env["actuation"]["command_delay_s"] == 2.0
    assert env["noncooperative"] == {
        "count": 1,
        "mode": "straight",
        "start_s": 0.0,
        "episode_share": 1.0,
        "declared": True,
        "detect_window_s": 3.0,
        "detect_horizon_s": 20.0,
        "detect_tol_m": 1.0,
    }
    summary = json.loads((out / "summary.json").read_text())
    assert summary["off_nominal"] == run["off_nominal"]
    res = summary["results"]["3"]
    assert res["min_separation_noncoop_km"]["n"] == 2
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert {r["wind_kt"] for r in rows} == {"10.0"}
    assert {r["track_window_s"] for r in rows} == {"3.0"}
    assert {r["coast_s"] for r in rows} == {"4.0"}
    assert {r["noncoop_mode"] for r in rows} == {"straight"}
    assert run_cli(["report", str(out), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep.md").read_text()
    assert "off-nominal: traffic noise 30 m" in text
    # another condition is another run: the folder refuses to mix them
    again = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out)]
    assert run_cli(again) == 2
    assert "off_nominal" in capsys.readouterr().err


def test_a_delayed_run_from_before_the_intent_broadcast_resumes_only_without_it(tmp_path, capsys):
    """Runs written before the intent broadcast flew compensated command delays with
    straight-flight predictions: such a folder resumes with ``--no-intent-broadcast``, and
    refuses the default; a run without a command delay resumes either way."""
    base = ["eval", *TINY, "--filter", "none", "--workers", "1"]
    delayed, nominal = tmp_path / "delayed", tmp_path / "nominal"
    assert run_cli([*base, "--out", str(delayed), "--command-delay-s", "2"]) == 0
    assert run_cli([*base, "--out", str(nominal), "--dropout", "0.1"]) == 0
    for out in (delayed, nominal):
        run = json.loads((out / "run.json").read_text())
        assert run["off_nominal"].pop("no_intent_broadcast") is False
        (out / "run.json").write_text(json.dumps(run))
        for p in (out / "trials").glob("*.json"):
            res = json.loads(p.read_text())
            res["spec"].pop("no_intent_broadcast")
            p.write_text(json.dumps(res))
    capsys.readouterr()
    assert run_cli([*base, "--out", str(delayed), "--command-delay-s", "2"]) == 2
    assert "off_nominal" in capsys.readouterr().err
    again = [*base, "--out", str(delayed), "--command-delay-s", "2", "--no-intent-broadcast"]
    assert run_cli(again) == 0
    assert json.loads((delayed / "timing.json").read_text())["trials_run"] == 0
    assert run_cli([*base, "--out", str(nominal), "--dropout", "0.1"]) == 0
    assert json.loads((nominal / "timing.json").read_text())["trials_run"] == 0


def test_nominal_flags_give_the_nominal_world():
    cfg = EvalConfig(scenario="merge", out="x")
    parts = off_nominal_parts(cfg)
    assert not any(p.enabled for p in parts.values())
    assert len(OFF_NOMINAL_FIELDS) == len(set(OFF_NOMINAL_FIELDS))


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--noise-m", "-1", "--noise-m -1.0 must be >= 0"),
        ("--dropout", "1", "--dropout 1.0 must be < 1"),
        ("--command-delay-s", "0.5", "--command-delay-s 0.5 must be a whole number"),
        ("--track-window-s", "2.5", "--track-window-s 2.5 must be a whole number"),
        ("--track-window-s", "-3", "--track-window-s -3.0 must be >= 0"),
        ("--coast-s", "1.5", "--coast-s 1.5 must be a whole number"),
        ("--coast-s", "-1", "--coast-s -1.0 must be >= 0"),
        ("--detect-window-s", "1.5", "--detect-window-s 1.5 must be a whole number"),
        ("--noncoop", "9", "exceeds the smallest aircraft count"),
        ("--fault-v-max-kt", "0", "--fault-v-max-kt 0.0 must be > 0"),
        ("--wind-spread-kt", "5", "--wind-spread-kt 5 exceeds --wind-kt 0"),
        ("--noncoop-declared", None, "--noncoop-declared needs --noncoop"),
        ("--wind-from-spread-deg", "200", "--wind-from-spread-deg 200.0 must be <= 180"),
    ],
)
def test_bad_off_nominal_values_exit_2_naming_the_flag(tmp_path, capsys, flag, value, message):
    argv = ["eval", *TINY, "--out", str(tmp_path / "r"), flag, *([] if value is None else [value])]
    assert run_cli(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_wind_spreads_vary_the_wind_per_trial_and_are_recorded(tmp_path, capsys):
    out = tmp_path / "run"
    flags = ["--wind-kt", "10", "--wind-spread-kt", "10", "--wind-from-spread-deg", "180"]
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out), *flags]
    assert run_cli(argv) == 0
    assert "off-nominal: wind 10 +- 10 kt any direction" in capsys.readouterr().out
    run = json.loads((out / "run.json").read_text())
    assert run["env_config"]["wind"]["speed_spread_kt"] == 10.0
    assert run["env_config"]["wind"]["from_deg_spread"] == 180.0
    assert run["off_nominal"]["wind_from_spread_deg"] == 180.0
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert {r["wind_spread_kt"] for r in rows} == {"10.0"}


def test_the_filter_is_told_the_declared_sensing_error():
    from experiments import trials

    spec = trials.TrialSpec(
        scenario="merge", agents=4, trial=0, seed=1, filter="cbf", noise_m=30.0, nav_noise_m=10.0
    )
    filt = trials._filter(spec, trials.env_config(spec))
    # the 5 s tracker's tracks: 30 m of noise over 5 receptions; navigation error as is
    want = trials.SENSING_ERROR_SIGMAS * (30.0**2 / 5 + 10.0**2) ** 0.5
    assert filt.config.sensing_error_m == pytest.approx(want)
    raw = dataclasses.replace(spec, track_window_s=0.0)
    raw_error = trials._filter(raw, trials.env_config(raw)).config.sensing_error_m
    assert raw_error == pytest.approx(trials.SENSING_ERROR_SIGMAS * (30.0**2 + 10.0**2) ** 0.5)
    nominal = trials.TrialSpec(scenario="merge", agents=4, trial=0, seed=1, filter="cbf")
    plain = trials._filter(nominal, trials.env_config(nominal))
    assert plain.config.sensing_error_m == 0.0
    assert filt.config.barrier_separation_m == pytest.approx(
        plain.config.barrier_separation_m + want
    )


def test_the_declared_error_covers_the_lead_time_of_delays():
    """With a sensing delay bridged by time stamps or a command delay bridged by latency
    compensation without the intent broadcast, a neighbour moved ahead in straight flight
    can be off by up to 1/2 sqrt((v_max omega_max)^2 + a^2) L^2; without the bridging, and
    for a command delay bridged with the neighbours' intents, nothing is added."""
    import math

    from experiments import trials

    def declared(**kw):
        spec = trials.TrialSpec(scenario="merge", agents=4, trial=0, seed=1, filter="cbf", **kw)
        return trials.declared_sensing_error_m(trials.env_config(spec))

    dyn = trials.env_config(trials.TrialSpec(scenario="merge", agents=4, trial=0, seed=1)).dynamics
    accel = math.hypot(dyn.v_max_mps * dyn.omega_max_radps, max(dyn.a_max_mps2, -dyn.a_min_mps2))
    straight = {"no_intent_broadcast": True}
    assert declared(command_delay_s=3.0, **straight) == pytest.approx(0.5 * accel * 9.0)
    assert declared(command_delay_s=3.0) == 0.0
    assert declared(sensing_delay_s=2.0) == pytest.approx(0.5 * accel * 4.0)
    assert declared(sensing_delay_s=2.0, command_delay_s=3.0) == pytest.approx(0.5 * accel * 4)
    assert declared(sensing_delay_s=2.0, command_delay_s=3.0, **straight) == pytest.approx(
        0.5 * accel * 25
    )
    assert declared(command_delay_s=3.0, no_delay_compensation=True) == 0.0
    assert declared(sensing_delay_s=2.0, no_sensing_extrapolation=True) == 0.0
    both = declared(command_delay_s=3.0, noise_m=30.0, track_window_s=0.0, **straight)
    assert both == pytest.approx(math.hypot(30.0, 0.5 * accel * 9.0))


def test_the_filter_is_told_the_lead_time_that_the_auto_evasion_reads():
    """The trial's CBF filter gets the declared lead time (bridged sensing delay plus
    command delay bridged without the intent broadcast, s); ``--evasion auto`` flies the
    predictive rule without one
    and the bearing rule with one; the default decay rate is 1 in the nominal world and
    0.6 in any off-nominal one (here delays, noise, wind, a non-cooperative aircraft)."""
    from experiments import evaluate, trials

    def built(**kw):
        spec = trials.TrialSpec(
            scenario="merge", agents=4, trial=0, seed=1, filter="cbf", evasion="auto", **kw
        )
        return trials.build_stack(spec, trials.env_config(spec)).safety_filter.config

    assert built().lead_time_s == 0.0 and built().predictive_evasion and built().gamma == 1.0
    delayed = built(sensing_delay_s=2.0, command_delay_s=3.0, no_intent_broadcast=True)
    assert delayed.lead_time_s == 5.0 and not delayed.predictive_evasion
    assert built(sensing_delay_s=2.0, command_delay_s=3.0).lead_time_s == 2.0
    intent = built(command_delay_s=3.0)
    assert intent.lead_time_s == 0.0 and intent.predictive_evasion and intent.gamma == 0.6
    assert delayed.gamma == 0.6 and built(command_delay_s=3.0, filter_gamma=0.8).gamma == 0.8
    for world in ({"noise_m": 30.0}, {"wind_kt": 10.0}, {"noncoop": 1}):
        off = built(**world)
        assert off.off_nominal and off.lead_time_s == 0.0 and off.gamma == 0.6
    assert built(command_delay_s=3.0, no_delay_compensation=True).lead_time_s == 0.0
    assert built(sensing_delay_s=2.0, no_sensing_extrapolation=True).lead_time_s == 0.0
    summary = {"filter": "cbf", "evasion": "predictive", "filter_walls": True}
    # written before the barrier was recorded: closest_approach
    label = "cbf+walls+predictive+condition+gamma0.6@closest_approach"
    assert evaluate.filter_label(summary) == label
    summary.update(
        evasion="auto",
        evade_trigger="safe_set",
        dynamics="paper",
        filter_gamma=None,
        filter_barrier="turn_aware",
    )
    assert evaluate.filter_label(summary) == "cbf+walls"  # the paper defaults


def test_a_run_without_dropout_records_no_coasting_and_old_dropout_runs_read_uncoasted(
    tmp_path, capsys
):
    """Coasting acts on dropout only: a run without dropout records ``coast_s`` 0; a run
    folder written before coasting existed reads as uncoasted, so resuming an old dropout
    run with coasting on refuses to mix the two."""
    plain = tmp_path / "plain"
    assert run_cli(["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(plain)]) == 0
    assert json.loads((plain / "run.json").read_text())["off_nominal"]["coast_s"] == 0.0
    out = tmp_path / "dropout"
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out)]
    assert run_cli([*argv, "--dropout", "0.2"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["off_nominal"]["coast_s"] == 5.0
    del run["off_nominal"]["coast_s"]  # as written before coasting existed
    (out / "run.json").write_text(json.dumps(run))
    capsys.readouterr()
    assert run_cli([*argv, "--dropout", "0.2"]) == 2
    assert "off_nominal" in capsys.readouterr().err
    assert run_cli([*argv, "--dropout", "0.2", "--coast-s", "0"]) == 0
