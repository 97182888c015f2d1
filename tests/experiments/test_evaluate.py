"""`layered-atm eval`: summary contract, bad flags, serial == parallel, resume."""

from __future__ import annotations

import csv
import json
import math

import pytest
from exp_helpers import TINY, run_cli

from experiments import evaluate
from experiments.eval_config import parse_heterogeneous
from experiments.trials import CURRENT_METRICS_KEY, TrialSpec, trial_seed
from layered_atm.validation import ConfigError


def test_summary_contract(tiny_run):
    d = json.loads((tiny_run / "summary.json").read_text())
    evaluate.validate_summary(d)
    assert d["scenario"] == "merge" and d["controller"] == "rule" and d["filter"] == "none"
    assert d["dynamics"] == "paper" and d["trials"] == 2 and d["seed"] == 0
    assert list(d["results"]) == ["2", "3"]
    for n in ("2", "3"):
        m = d["results"][n]
        for key in evaluate.METRICS:
            assert set(m[key]) == {"mean", "std", "n", "ci95"}
        assert 0.0 <= m["conformance_pct"]["mean"] <= 100.0
        assert m["completion_pct"]["mean"] == 100.0
        assert m["avg_speed_kt"]["mean"] > 30.0
        assert m["filter_intervention_pct"]["mean"] == 0.0
    assert set(d["routes"]["2"]) == {"R1", "R2"}


def test_trial_stats_give_the_t_interval_of_the_mean():
    st = evaluate.trial_stats([1.0, 2.0, 3.0, None, float("nan")])
    assert st["n"] == 3 and st["mean"] == 2.0 and st["std"] == 1.0
    assert math.isclose(st["ci95"], 4.302652729911275 / math.sqrt(3))  # t_{0.975, 2}
    assert evaluate.trial_stats([5.0]) == {"mean": 5.0, "std": 0.0, "n": 1, "ci95": None}
    assert evaluate.trial_stats([None]) == {"mean": None, "std": None, "n": 0, "ci95": None}
    # summaries of version 1 (mean and std only) are still valid
    assert evaluate.is_stat({"mean": 1.0, "std": 0.0})
    assert not evaluate.is_stat({"mean": 1.0, "std": 0.0, "median": 1.0})


def test_trial_records(tiny_run):
    rows = list(csv.DictReader((tiny_run / "trials.csv").open()))
    assert len(rows) == 4
    assert [(r["agents"], r["trial"]) for r in rows] == [
        ("2", "0"),
        ("2", "1"),
        ("3", "0"),
        ("3", "1"),
    ]
    assert rows[0]["seed"] == str(trial_seed(0, 2, 0))
    assert rows[0]["filter"] == "none" and rows[0]["scenario"] == "merge"
    assert math.isfinite(float(rows[0]["conformance_pct"]))
    assert (tiny_run / "episodes" / "N002_t0000.npz").is_file()
    assert not (tiny_run / "episodes" / "N002_t0001.npz").exists()
    assert (tiny_run / "routes.csv").is_file()


def test_validate_summary_rejects_broken():
    with pytest.raises(ConfigError, match="missing key 'results'"):
        evaluate.validate_summary(
            {
                "scenario": "m",
                "controller": "rule",
                "filter": "none",
                "dynamics": "paper",
                "trials": 1,
                "seed": 0,
            }
        )
    bad = {
        "scenario": "m",
        "controller": "rule",
        "filter": "none",
        "dynamics": "paper",
        "trials": 1,
        "seed": 0,
        "results": {"10": {"conformance_pct": {"mean": 1}}},
    }
    with pytest.raises(ConfigError, match="lacks 'completion_pct'"):
        evaluate.validate_summary(bad)


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--scenario", "atlantis"], "neither a built-in"),
        (["--scenario", "merge", "--agents", "0"], "--agents 0"),
        (["--scenario", "merge", "--policy", "/no/such/policy.pt"], "file not found"),
        (["--scenario", "merge", "--trials", "0"], "--trials 0"),
        (["--scenario", "merge", "--heterogeneous", "7", "--agents", "5"], "exceeds"),
        (["--scenario", "merge", "--heterogeneous", "1.5"], "--heterogeneous"),
    ],
)
def test_bad_flags_exit_2(tmp_path, capsys, argv, msg):
    rc = run_cli(["eval", *argv, "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_bad_choice_flags_exit_2(tmp_path, capsys):
    assert run_cli(["eval", "--scenario", "merge", "--filter", "foo", "--out", str(tmp_path)]) == 2
    assert "invalid choice: 'foo'" in capsys.readouterr().err
    assert run_cli(["eval", "--scenario", "merge", "--dynamics", "x", "--out", str(tmp_path)]) == 2


def test_each_dynamics_profile_gets_the_policy_trained_for_it(capsys):
    from experiments import trials

    assert trials.default_policy_for("paper") == "default"
    assert trials.default_policy_for("authors_code") == "authors_code"
    trials.check_policy("authors_code", "authors_code")
    assert "warning" not in capsys.readouterr().err
    trials.check_policy("default", "authors_code")
    assert "trained under the 'paper' dynamics profile" in capsys.readouterr().err


def test_serial_equals_parallel(tmp_path):
    args = [*TINY, "--agents", "3", "--filter", "cbf", "--heterogeneous", "1"]
    assert run_cli(["eval", *args, "--workers", "1", "--out", str(tmp_path / "s")]) == 0
    assert run_cli(["eval", *args, "--workers", "2", "--out", str(tmp_path / "p")]) == 0
    s = (tmp_path / "s" / "summary.json").read_text()
    p = (tmp_path / "p" / "summary.json").read_text()
    assert s == p
    d = json.loads(s)
    assert d["filter"] == "cbf" and d["num_slow"] == {"3": 1}


def test_resume_skips_finished_trials(tmp_path):
    out = tmp_path / "r"
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out)]
    assert run_cli(argv) == 0
    # mark one finished trial; drop another: only the dropped one may run again
    marked = out / "trials" / "N002_t0000.json"
    res = json.loads(marked.read_text())
    res["row"]["conformance_pct"] = 12.5
    marked.write_text(json.dumps(res))
    (out / "trials" / "N003_t0001.json").unlink()
    assert run_cli(argv) == 0
    timing = json.loads((out / "timing.json").read_text())
    assert timing["trials_run"] == 1 and timing["trials_resumed"] == 3
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert float(rows[0]["conformance_pct"]) == 12.5
    assert (out / "trials" / "N003_t0001.json").is_file()
    # the same folder with other settings is refused
    other = ["eval", *TINY, "--filter", "cbf", "--workers", "1", "--out", str(out)]
    assert run_cli(other) == 2


def test_trial_seeds_are_deterministic_and_distinct():
    seeds = {trial_seed(0, n, t) for n in (10, 20) for t in range(50)}
    assert len(seeds) == 100
    assert trial_seed(3, 10, 4) == trial_seed(3, 10, 4)
    assert trial_seed(3, 10, 4) != trial_seed(4, 10, 4)
    spec = TrialSpec(scenario="merge", agents=2, trial=0, seed=1)
    assert TrialSpec(**json.loads(json.dumps(spec.to_dict()))) == spec


def test_heterogeneous_fraction_and_episode_defaults():
    from layered_atm import load_network
    from layered_atm.config import EnvConfig

    assert evaluate.num_slow_for(parse_heterogeneous("0.3"), 10) == 3
    assert evaluate.num_slow_for(parse_heterogeneous("0.25"), 10) == 3  # round half up
    assert evaluate.num_slow_for(parse_heterogeneous("4"), 10) == 4
    cfg = EnvConfig()
    for name in ("merge", "double_merge", "split_merge", "combined"):
        net = load_network(name)
        t10 = evaluate.default_episode_s(net, 10, cfg)
        t40 = evaluate.default_episode_s(net, 40, cfg)
        assert 200 <= t10 <= t40
        # room for the last metered aircraft to fly the longest route at 100 kt
        per_entry = -(-40 // len(net.entry_corridors))
        longest = max(net.route_length_km(i) for i in range(len(net.routes))) + 1.0
        assert t40 >= (per_entry - 1) * cfg.metering_interval_s + longest * 1000 / 51.4


def test_ray_backend_matches_local(tmp_path):
    pytest.importorskip("ray")
    args = [*TINY, "--filter", "none"]
    assert run_cli(["eval", *args, "--workers", "1", "--out", str(tmp_path / "s")]) == 0
    assert (
        run_cli(["eval", *args, "--workers", "2", "--backend", "ray", "--out", str(tmp_path / "r")])
        == 0
    )
    assert (tmp_path / "s" / "summary.json").read_text() == (
        tmp_path / "r" / "summary.json"
    ).read_text()


def test_filter_walls_flag_reaches_the_filter_and_the_records(tmp_path, capsys):
    from experiments import trials

    rc = run_cli(["eval", *TINY, "--filter", "none", "--filter-walls", "--out", str(tmp_path)])
    assert rc == 2
    assert "--filter-walls needs --filter cbf" in capsys.readouterr().err
    out = tmp_path / "walls"
    argv = [
        "eval",
        *TINY,
        "--agents",
        "3",
        "--trials",
        "1",
        "--filter",
        "cbf",
        "--filter-walls",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    assert run_cli(argv) == 0
    d = json.loads((out / "summary.json").read_text())
    assert d["filter"] == "cbf" and d["filter_walls"] is True
    assert evaluate.filter_label(d) == "cbf+walls"
    assert list(csv.DictReader((out / "trials.csv").open()))[0]["filter_walls"] == "True"
    spec = TrialSpec(**json.loads((out / "trials" / "N003_t0000.json").read_text())["spec"])
    cfg = trials.env_config(spec)
    assert trials.build_stack(spec, cfg).safety_filter.config.corridor_walls is True
    plain = TrialSpec(**{**spec.to_dict(), "filter_walls": False})
    assert trials.build_stack(plain, cfg).safety_filter.config.corridor_walls is False
    # walls on and off are different runs: the folder is not reused for the other one
    assert run_cli([a for a in argv if a != "--filter-walls"]) == 2
    bad = {**d, "filter": "none"}
    with pytest.raises(ConfigError, match="'filter_walls' is only true with 'filter' 'cbf'"):
        evaluate.validate_summary(bad)


def _as_written_before(out, key: str) -> None:
    """Rewrite the run folder ``out`` as a run from before ``key`` existed: without it in
    ``run.json`` and in every trial's spec."""
    run = json.loads((out / "run.json").read_text())
    run.pop(key)
    (out / "run.json").write_text(json.dumps(run))
    for p in (out / "trials").glob("*.json"):
        res = json.loads(p.read_text())
        res["spec"].pop(key)
        p.write_text(json.dumps(res))


def test_a_run_folder_from_before_filter_walls_resumes(tmp_path):
    out = tmp_path / "old"
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out)]
    assert run_cli(argv) == 0
    _as_written_before(out, "filter_walls")
    assert run_cli(argv) == 0
    assert json.loads((out / "timing.json").read_text())["trials_run"] == 0


def test_trials_written_under_earlier_metric_definitions_are_rerun(tmp_path, capsys):
    out = tmp_path / "old_metrics"
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out)]
    assert run_cli(argv) == 0
    first = sorted((out / "trials").glob("*.json"))[0]
    res = json.loads(first.read_text())
    del res["row"][CURRENT_METRICS_KEY]
    first.write_text(json.dumps(res))
    capsys.readouterr()
    assert run_cli(argv) == 0
    assert json.loads((out / "timing.json").read_text())["trials_run"] == 1
    assert "earlier definitions" in capsys.readouterr().err
    assert CURRENT_METRICS_KEY in json.loads(first.read_text())["row"]


def test_corridor_conformance_is_recorded_per_trial_and_pooled_in_the_summary(tiny_run):
    rows = list(csv.DictReader((tiny_run / "corridors.csv").open()))
    d = json.loads((tiny_run / "summary.json").read_text())
    corridors = [c for c in d["corridors"]["2"]]
    assert {r["corridor"] for r in rows} == set(corridors)
    for n in ("2", "3"):
        for cid, st in d["corridors"][n].items():
            mine = [r for r in rows if r["agents"] == n and r["corridor"] == cid]
            t = [float(r["in_corridor_s"]) for r in mine]
            assert st["in_corridor_s"] == pytest.approx(sum(t) / len(t))
            if sum(t):
                out = sum(
                    float(r["in_corridor_s"]) * float(r["outside_pct"]) / 100
                    for r in mine
                    if float(r["in_corridor_s"])
                )
                assert st["outside_pct"] == pytest.approx(100 * out / sum(t))


def test_spawn_lookahead_flag_reaches_the_simulator_and_the_records(tmp_path, capsys):
    from experiments import trials

    net = tmp_path / "through.yaml"
    net.write_text(
        "name: through\ncorridors:\n  - {id: A, entry: [0, 0], exit: [1, 0]}\n"
        "  - {id: B, entry: [4, 1], exit: [6, 1]}\nroutes: [[A, B], [B]]\n"
    )
    out = tmp_path / "look"
    argv = [
        "eval",
        "--scenario",
        str(net),
        "--agents",
        "2",
        "--trials",
        "1",
        "--controller",
        "rule",
        "--filter",
        "none",
        "--episode-s",
        "30",
        "--workers",
        "1",
        "--no-progress",
        "--spawn-lookahead-s",
        "20",
        "--out",
        str(out),
    ]
    assert run_cli(argv) == 0
    cap = capsys.readouterr()
    assert "warning: through: the approach to entry corridor B lies 0.000 km" in cap.err
    assert "spawn look-ahead 20 s" in cap.err + cap.out
    d = json.loads((out / "summary.json").read_text())
    evaluate.validate_summary(d)
    assert d["spawn_lookahead_s"] == 20.0
    assert any("route R1" in m for m in d["network_warnings"])
    assert list(csv.DictReader((out / "trials.csv").open()))[0]["spawn_lookahead_s"] == "20.0"
    spec = TrialSpec(**json.loads((out / "trials" / "N002_t0000.json").read_text())["spec"])
    assert trials.env_config(spec).spawn_lookahead_s == 20.0
    # another look-ahead is another run: the folder is not reused for it
    assert run_cli([*argv[:-4], "--out", str(out)]) == 2
    assert "spawn_lookahead_s differ" in capsys.readouterr().err
    # a folder written before the flag existed ran the distance check alone (0 s): it
    # resumes for --spawn-lookahead-s 0, not for the default look-ahead
    _as_written_before(out, "spawn_lookahead_s")
    assert run_cli([*argv[:-4], "--out", str(out)]) == 2
    assert "spawn_lookahead_s differ" in capsys.readouterr().err
    assert run_cli([*argv[:-4], "--spawn-lookahead-s", "0", "--out", str(out)]) == 0
    assert json.loads((out / "timing.json").read_text())["trials_run"] == 0


def test_evasion_flags_reach_the_filter_and_the_records(tmp_path, capsys):
    from experiments import trials

    out = tmp_path / "pred"
    head = ["eval", *TINY, "--agents", "3", "--trials", "1", "--filter", "cbf"]
    tail = ["--workers", "1", "--out", str(out)]
    argv = [*head, "--evasion", "predictive", *tail]
    assert run_cli(argv) == 0
    assert "filter cbf+predictive" in capsys.readouterr().out
    d = json.loads((out / "summary.json").read_text())
    assert (d["evasion"], d["evade_trigger"]) == ("predictive", "safe_set")
    assert evaluate.filter_label(d) == "cbf+predictive"
    row = list(csv.DictReader((out / "trials.csv").open()))[0]
    assert (row["evasion"], row["evade_trigger"]) == ("predictive", "safe_set")
    spec = TrialSpec(**json.loads((out / "trials" / "N003_t0000.json").read_text())["spec"])
    cfg = trials.env_config(spec)
    built = trials.build_stack(spec, cfg).safety_filter.config
    assert (built.evasion, built.evade_trigger) == ("predictive", "safe_set")
    plain = TrialSpec(**{**spec.to_dict(), "evasion": None, "evade_trigger": None})
    built = trials.build_stack(plain, cfg).safety_filter.config
    assert (built.evasion, built.evade_trigger) == ("auto", "safe_set")  # the paper defaults
    # the default rule is another run: the folder is not reused for it
    assert run_cli([*head, *tail]) == 2
    with pytest.raises(ConfigError, match="'evasion' is only 'predictive' with 'filter' 'cbf'"):
        evaluate.validate_summary({**d, "filter": "none"})
    # a folder written before the rule and the trigger were recorded flew bearing and
    # condition: it resumes for those flags, and is another run than the defaults
    old = tmp_path / "old"
    argv = [*head, "--evasion", "bearing", "--evade-trigger", "condition", *tail[:-1], str(old)]
    assert run_cli(argv) == 0
    d = json.loads((old / "summary.json").read_text())
    assert evaluate.filter_label(d) == "cbf+bearing+condition"
    for key in ("evasion", "evade_trigger"):
        _as_written_before(old, key)
    assert run_cli(argv) == 0
    assert json.loads((old / "timing.json").read_text())["trials_run"] == 0
    assert run_cli([*head, *tail[:-1], str(old)]) == 2
    label = evaluate.filter_label({"filter": "cbf", "dynamics": "paper"})
    assert label == "cbf+bearing+condition+gamma0.6@closest_approach"  # what paper flew then
    assert evaluate.filter_label({"filter": "cbf", "dynamics": "authors_code"}) == "cbf"


def test_filter_gamma_reaches_the_filter_and_old_folders_read_as_gamma_0_6(tmp_path, capsys):
    """``--filter-gamma`` sets the CBF decay rate of the trials, is recorded and labelled;
    a folder written before the field existed flew 0.6 under ``paper``: it resumes for
    ``--filter-gamma 0.6`` and is another run than the default (gamma 1 without delays)."""
    from experiments import trials

    head = ["eval", *TINY, "--agents", "3", "--trials", "1", "--filter", "cbf", "--workers", "1"]
    out = tmp_path / "g08"
    assert run_cli([*head, "--filter-gamma", "0.8", "--out", str(out)]) == 0
    assert "filter cbf+gamma0.8" in capsys.readouterr().out
    d = json.loads((out / "summary.json").read_text())
    assert d["filter_gamma"] == 0.8 and evaluate.filter_label(d) == "cbf+gamma0.8"
    from experiments import report

    assert report.group_runs([(out, d)])[0]["filters"] == ["cbf+gamma0.8"]  # reported
    spec = TrialSpec(**json.loads((out / "trials" / "N003_t0000.json").read_text())["spec"])
    assert trials.build_stack(spec, trials.env_config(spec)).safety_filter.config.gamma == 0.8
    plain = TrialSpec(**{**spec.to_dict(), "filter_gamma": None})
    assert trials.build_stack(plain, trials.env_config(plain)).safety_filter.config.gamma == 1.0
    old = tmp_path / "old"
    argv = [*head, "--filter-gamma", "0.6", "--out", str(old)]
    assert run_cli(argv) == 0
    _as_written_before(old, "filter_gamma")
    assert run_cli(argv) == 0
    assert json.loads((old / "timing.json").read_text())["trials_run"] == 0
    assert run_cli([*head, "--out", str(old)]) == 2
    assert "filter_gamma differ" in capsys.readouterr().err
    assert run_cli([*head, "--filter-gamma", "1.5", "--out", str(tmp_path / "bad")]) == 2
    assert "--filter-gamma 1.5" in capsys.readouterr().err
    none = [
        "eval",
        *TINY,
        "--filter",
        "none",
        "--filter-gamma",
        "0.6",
        "--out",
        str(tmp_path / "n"),
    ]
    assert run_cli(none) == 2
    assert "--filter-gamma 0.6 needs --filter cbf" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="'filter_gamma' is only set with 'filter' 'cbf'"):
        evaluate.validate_summary({**d, "filter": "none"})


def test_filter_barrier_reaches_the_filter_and_old_folders_read_as_closest_approach(
    tmp_path, capsys
):
    """``--filter-barrier`` sets the CBF filter's separation barrier, is recorded and
    labelled where it is not the profile's (``cbf@closest_approach`` under ``paper``,
    reported apart from ``cbf``, whose default is ``turn_aware``); a folder written before
    the field existed flew ``closest_approach``: it resumes for ``--filter-barrier
    closest_approach`` and is another run than the default."""
    from experiments import report, trials

    head = ["eval", *TINY, "--agents", "3", "--trials", "1", "--filter", "cbf", "--workers", "1"]
    out = tmp_path / "straight"
    assert run_cli([*head, "--filter-barrier", "closest_approach", "--out", str(out)]) == 0
    assert "filter cbf@closest_approach" in capsys.readouterr().out
    d = json.loads((out / "summary.json").read_text())
    assert d["filter_barrier"] == "closest_approach"
    assert evaluate.filter_label(d) == "cbf@closest_approach"
    assert report.group_runs([(out, d)])[0]["filters"] == ["cbf@closest_approach"]
    spec = TrialSpec(**json.loads((out / "trials" / "N003_t0000.json").read_text())["spec"])
    built = trials.build_stack(spec, trials.env_config(spec)).safety_filter.config
    assert built.barrier == "closest_approach"
    default = tmp_path / "default"
    assert run_cli([*head, "--out", str(default)]) == 0
    assert "filter cbf |" in capsys.readouterr().out
    dd = json.loads((default / "summary.json").read_text())
    assert dd["filter_barrier"] == "turn_aware" and evaluate.filter_label(dd) == "cbf"
    authors = {**dd, "dynamics": "authors_code", "filter_barrier": "closest_approach"}
    assert "@" not in evaluate.filter_label(authors)  # the authors_code default
    _as_written_before(out, "filter_barrier")
    argv = [*head, "--filter-barrier", "closest_approach", "--out", str(out)]
    assert run_cli(argv) == 0
    assert json.loads((out / "timing.json").read_text())["trials_run"] == 0
    assert run_cli([*head, "--out", str(out)]) == 2
    assert "filter_barrier differ" in capsys.readouterr().err
    bad = [*head, "--filter-barrier", "straight", "--out", str(tmp_path / "bad")]
    assert run_cli(bad) == 2
    assert "--filter-barrier: invalid choice: 'straight'" in capsys.readouterr().err
    none = ["eval", *TINY, "--filter", "none", "--filter-barrier", "route"]
    assert run_cli([*none, "--out", str(tmp_path / "n")]) == 2
    assert "--filter-barrier route needs --filter cbf" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="'filter_barrier' is only 'turn_aware' with"):
        evaluate.validate_summary({**dd, "filter": "none"})
    # what a run records: the one named, else the profile's for cbf, else the unused one
    assert trials.run_barrier("cbf", "paper", None) == "turn_aware"
    assert trials.run_barrier("cbf", "authors_code", None) == "closest_approach"
    assert trials.run_barrier("none", "paper", None) == "closest_approach"
    assert trials.run_barrier("cbf", "paper", "route") == "route"


def test_the_eval_barrier_names_are_the_filters():
    from experiments.eval_config import FILTER_BARRIERS
    from safety.barriers import BARRIERS

    assert FILTER_BARRIERS == tuple(BARRIERS)
