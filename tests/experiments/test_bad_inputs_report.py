"""Bad inputs to `report`, `plot` and the eval resume store: one line naming the input,
exit code 2 (or a warning and a skip where other inputs are good), nothing half-written."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from exp_helpers import TINY, run_cli

from experiments import plots, report
from experiments.trials import CURRENT_METRICS_KEY, TrialSpec, TrialStore, load_episode
from layered_atm.validation import ConfigError


def copy_run(src, dst, episodes=("N002_t0000.npz",)):
    """A copy of an eval folder with only ``episodes`` kept (fewer figures, faster)."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("report.*", "plots"))
    for ep in (dst / "episodes").glob("*.npz"):
        if ep.name not in episodes:
            ep.unlink()
    return dst


def one_error_line(capsys, cmd):
    err = capsys.readouterr().err
    assert err.startswith(f"layered-atm {cmd}: error: ") and err.count("\n") == 1, err
    return err


def truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


BAD_SUMMARIES = {
    "truncated": None,
    "list": "[]",
    "number": "5",
    "routes not an object": "routes",
    "flow parameter unknown": "flow_parameters",
}


def spoil_summary(d, kind):
    p = d / "summary.json"
    if kind == "truncated":
        truncate(p)
    elif kind == "routes not an object":
        p.write_text(json.dumps({**json.loads(p.read_text()), "routes": 5}))
    elif kind == "flow parameter unknown":
        p.write_text(json.dumps({**json.loads(p.read_text()), "flow_parameters": {"gap": 1}}))
    else:
        p.write_text(BAD_SUMMARIES[kind])
    return p


# ---------------------------------------------------------------------------- report
@pytest.mark.parametrize("kind", BAD_SUMMARIES)
def test_report_of_one_bad_summary_names_it(tiny_run, tmp_path, capsys, kind):
    d = copy_run(tiny_run, tmp_path / "run")
    p = spoil_summary(d, kind)
    assert run_cli(["report", str(d)]) == 2
    assert str(p) in one_error_line(capsys, "report")
    assert not list(d.glob("report.*"))


def test_report_skips_bad_folders_and_reports_the_good(tiny_run, tmp_path, capsys):
    root = tmp_path / "reproduce"  # one folder per run, as reproduce writes them
    copy_run(tiny_run, root / "merge_hom_none")
    bad = [
        spoil_summary(copy_run(tiny_run, root / f"merge_hom_{k}"), kind)
        for k, kind in (("cut", "truncated"), ("list", "list"))
    ]
    assert run_cli(["report", str(root)]) == 0
    out, err = capsys.readouterr()
    assert f"wrote {root / 'report.md'}" in out
    assert "C% [none]" in (root / "report.md").read_text()
    lines = err.splitlines()
    assert len(lines) == 2 and all(ln.startswith("warning: skipping ") for ln in lines)
    assert str(bad[0]) in lines[0] and "not valid JSON" in lines[0]  # sorted: cut < list
    assert str(bad[1]) in lines[1] and "JSON object" in lines[1]


def test_report_with_no_good_folder_fails_on_one_line(tiny_run, tmp_path, capsys):
    for k in ("a", "b"):
        spoil_summary(copy_run(tiny_run, tmp_path / k), "truncated")
    assert run_cli(["report", str(tmp_path)]) == 2
    err = one_error_line(capsys, "report")
    assert "no valid summary.json (2 skipped, the first: " in err
    assert str(tmp_path / "a" / "summary.json") in err


def test_report_shows_a_mean_without_std(tiny_run, tmp_path):
    d = copy_run(tiny_run, tmp_path / "run")
    s = json.loads((d / "summary.json").read_text())
    s["results"]["2"]["avg_speed_kt"] = {"mean": 101.25, "std": None}
    (d / "summary.json").write_text(json.dumps(s))
    assert run_cli(["report", str(d), "--format", "md"]) == 0
    assert "| 101.2 |" in (d / "report.md").read_text()


def test_report_refuses_an_out_it_cannot_write(tiny_run, tmp_path, capsys):
    d = copy_run(tiny_run, tmp_path / "run")
    afile = tmp_path / "notes"
    afile.write_text("keep me")
    for out in (afile, afile / "report", tmp_path):
        assert run_cli(["report", str(d), "--out", str(out)]) == 2
        assert "--out" in one_error_line(capsys, "report")
        with pytest.raises(ConfigError, match="^--out "):
            report.write_report(d, out)
    assert afile.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "run"]
    # the report's own files may be overwritten
    assert run_cli(["report", str(d), "--out", str(tmp_path / "r.md")]) == 0
    assert run_cli(["report", str(d), "--out", str(tmp_path / "r.md")]) == 0


# ---------------------------------------------------------------------------- plot
def spoil_episode(path, kind):
    if kind == "cut in half":
        truncate(path)
    elif kind == "zero bytes":
        path.write_bytes(b"")
    else:  # a valid npz without the speeds
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files if k != "speed"}
        np.savez(path, **arrays)


EPISODE_DAMAGE = ("cut in half", "zero bytes", "missing array")


@pytest.mark.parametrize("kind", EPISODE_DAMAGE)
def test_load_episode_names_a_bad_file(tiny_run, tmp_path, kind):
    p = tmp_path / "N002_t0000.npz"
    shutil.copy(tiny_run / "episodes" / p.name, p)
    spoil_episode(p, kind)
    with pytest.raises(ConfigError, match=f"^{p}: not a readable episode file"):
        load_episode(p)


@pytest.mark.parametrize("kind", EPISODE_DAMAGE)
def test_plot_of_only_bad_episodes_fails_and_leaves_no_folder(tiny_run, tmp_path, capsys, kind):
    d = copy_run(tiny_run, tmp_path / "run")
    ep = d / "episodes" / "N002_t0000.npz"
    spoil_episode(ep, kind)
    assert run_cli(["plot", str(d), "--gif", "none"]) == 2
    assert str(ep) in one_error_line(capsys, "plot")
    assert not (d / "plots").exists()


def test_plot_of_a_bad_summary_names_it(tiny_run, tmp_path, capsys):
    d = copy_run(tiny_run, tmp_path / "run")
    p = spoil_summary(d, "truncated")
    assert run_cli(["plot", str(d)]) == 2
    assert str(p) in one_error_line(capsys, "plot")
    assert not (d / "plots").exists()


def test_plot_skips_bad_folders_and_episodes(tiny_run, tmp_path, capsys):
    copy_run(tiny_run, tmp_path / "good")
    bad_summary = spoil_summary(copy_run(tiny_run, tmp_path / "sum"), "list")
    bad_ep = copy_run(tiny_run, tmp_path / "ep") / "episodes" / "N002_t0000.npz"
    spoil_episode(bad_ep, "zero bytes")
    out = tmp_path / "figs"
    assert run_cli(["plot", str(tmp_path), "--out", str(out), "--gif", "none"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        f"merge_N002_rule_none_hom_t0000_{k}.png" for k in ("heatmap", "throughput", "traj")
    ]
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and all(ln.startswith("warning: skipping ") for ln in lines)
    assert str(bad_ep) in lines[0] and str(bad_summary) in lines[1]


def test_plot_refuses_an_out_it_cannot_write(tiny_run, tmp_path, capsys):
    d = copy_run(tiny_run, tmp_path / "run")
    afile = tmp_path / "fig.png"
    afile.write_text("keep me")
    for out in (afile, afile / "sub"):
        assert run_cli(["plot", str(d), "--out", str(out)]) == 2
        assert "--out" in one_error_line(capsys, "plot")
        with pytest.raises(ConfigError, match="^--out "):
            plots.plot_dir(d, out)
    assert afile.read_text() == "keep me"
    assert not (d / "plots").exists()


def test_plot_that_fails_midway_removes_what_it_wrote(tiny_run, tmp_path, monkeypatch):
    d = copy_run(tiny_run, tmp_path / "run")

    def broken(path, *args, **kwargs):
        raise RuntimeError("disk gone")

    monkeypatch.setattr(plots, "plot_heatmap", broken)
    with pytest.raises(RuntimeError, match="disk gone"):
        plots.plot_dir(d, tmp_path / "new" / "figs", gif="none")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


# ---------------------------------------------------------------------------- resume store
SPEC = TrialSpec(scenario="merge", agents=2, trial=0, seed=1)
BAD_TRIALS = {
    "empty object": {},
    "list": [],
    "spec a number": {"spec": 5},
    "unknown spec field": {"spec": {**SPEC.to_dict(), "wind": 3}},
    "spec field of the wrong type": {"spec": {**SPEC.to_dict(), "agents": "2"}},
    "no row": {"spec": SPEC.to_dict(), "routes": [], "wall_s": 1.0},
    "routes not a list": {"spec": SPEC.to_dict(), "row": {}, "routes": 3, "wall_s": 1.0},
}


@pytest.mark.parametrize("kind", [*BAD_TRIALS, "truncated"])
def test_trial_store_treats_a_bad_trial_file_as_not_done(tmp_path, capsys, kind):
    store = TrialStore(tmp_path)
    row = {"conformance_pct": 1.0, CURRENT_METRICS_KEY: 2.0}
    store.save({"spec": SPEC.to_dict(), "row": row, "routes": [], "wall_s": 1.0})
    assert store.load(SPEC)["row"] == row
    assert capsys.readouterr().err == ""
    p = store.path(SPEC)
    if kind == "truncated":
        truncate(p)
    else:
        p.write_text(json.dumps(BAD_TRIALS[kind]))
    assert store.load(SPEC) is None
    assert store.split([SPEC]) == ([], [SPEC])
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and err[0].startswith(f"warning: {p}: not a valid trial result")


def test_eval_reruns_and_overwrites_a_bad_trial_file(tiny_run, tmp_path, capsys):
    d = copy_run(tiny_run, tmp_path / "run")
    bad = d / "trials" / "N003_t0001.json"
    bad.write_text("{}")
    argv = ["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(d)]
    assert run_cli(argv) == 0
    assert json.loads((d / "timing.json").read_text())["trials_run"] == 1
    assert str(bad) in capsys.readouterr().err
    assert json.loads(bad.read_text())["spec"]["trial"] == 1
    assert (d / "summary.json").read_text() == (tiny_run / "summary.json").read_text()
