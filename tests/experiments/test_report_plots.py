"""`layered-atm report` / `plot` / ablations on the shared tiny runs."""

from __future__ import annotations

import json

import pytest
from exp_helpers import run_cli

from experiments.ablations import curriculum, filter_vs_none, filter_walls
from layered_atm.validation import ConfigError


def test_report_side_by_side(tiny_run, tiny_cbf_run):
    root = tiny_run.parent
    assert run_cli(["report", str(root)]) == 0
    md = (root / "report.md").read_text()
    assert "C% [none]" in md and "C% [cbf]" in md and "C% [paper]" in md
    # the paper's table (its number and caption) holds the paper's setting, no filter
    assert "**Table III:** Performance metrics for the single-merge corridor scenario." in md
    paper_table = md.split("**Table III:**")[1].split("**Table")[0]
    assert "C% [none]" in paper_table and "[cbf]" not in paper_table
    # the filter comparison, the extras and the routes (3 aircraft, not the paper's 40)
    # are ours
    for k, what in (
        (1, "without and with the filter"),
        (2, "extra metrics"),
        (3, "statistics by route, 3 aircraft"),
    ):
        assert f"**Table A{k} (ours):** " in md and what in md.split(f"A{k} (ours):")[1]
    assert "**Table II:**" not in md and "**Table VII" not in md
    tex = (root / "report.tex").read_text()
    assert r"\begin{tabular}" in tex and r"C\% [cbf]" in tex
    assert r"\renewcommand{\thetable}{III}" in tex and r"\renewcommand{\thetable}{A1}" in tex
    # a single folder works too
    assert run_cli(["report", str(tiny_run), "--format", "md"]) == 0
    assert "C% [cbf]" not in (tiny_run / "report.md").read_text()


def test_report_and_plot_bad_dir(tmp_path, capsys):
    assert run_cli(["report", str(tmp_path / "nothing")]) == 2
    assert run_cli(["plot", str(tmp_path)]) == 2
    assert "no eval output" in capsys.readouterr().err


def test_plot_writes_pngs_and_gif(tiny_run, tmp_path):
    out = tmp_path / "fig"
    assert run_cli(["plot", str(tiny_run), "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    for suffix in ("_traj.png", "_heatmap.png", "_throughput.png"):
        assert any(n.endswith(suffix) for n in names), names
    gifs = [n for n in names if n.endswith(".gif")]
    assert len(gifs) == 1
    from PIL import Image

    with Image.open(out / gifs[0]) as im:
        assert im.n_frames > 5
    with Image.open(out / [n for n in names if n.endswith("_traj.png")][0]) as im:
        assert im.size[0] > 300


def test_ablation_filter_vs_none(tmp_path):
    text = filter_vs_none.run(
        [
            "--agents",
            "2",
            "--trials",
            "1",
            "--episode-s",
            "130",
            "--controller",
            "rule",
            "--workers",
            "1",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    assert "| 2 | conformance_pct |" in text and "cbf - none" in text
    assert (tmp_path / "comparison.md").is_file()


def test_ablation_filter_vs_none_flies_every_arm_through_the_flow_layer(tmp_path):
    argv = ["--agents", "2", "--trials", "1", "--episode-s", "130", "--controller", "rule"]
    filter_vs_none.run(
        [*argv, "--workers", "1", "--no-progress", "--flow", "adaptive", "--out", str(tmp_path)]
    )
    for arm in ("none", "cbf", "mvp"):
        assert json.loads((tmp_path / arm / "run.json").read_text())["flow"] == "adaptive"


def test_filter_variants_fly_with_the_rule_based_controller(tmp_path):
    """Several trials of the rule-based controller fly the variants in lockstep (one
    proposal for all)."""
    text = filter_vs_none.run(
        [
            "--agents",
            "3",
            "--trials",
            "2",
            "--episode-s",
            "60",
            "--controller",
            "rule",
            "--variants",
            "turn_aware",
            "--variants-only",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    assert "| turn_aware | 3 |" in text and "| none | 3 |" in text


def test_filter_variant_labels_give_their_fields_and_bad_ones_are_named():
    f = filter_vs_none.variant_fields
    assert f("closest_approach") == {"barrier": "closest_approach", "corridor_walls": False}
    assert f("route+walls+safe_set") == {
        "barrier": "route",
        "corridor_walls": True,
        "evade_trigger": "safe_set",
    }
    assert f("closest_approach+gamma1")["gamma"] == 1.0
    assert f("closest_approach+equal")["gamma"] == 0.3
    assert f("closest_approach+walls+predictive")["evasion"] == "predictive"
    assert f("closest_approach+condition+bearing") == {
        "barrier": "closest_approach",
        "corridor_walls": False,
        "evade_trigger": "condition",
        "evasion": "bearing",
    }
    assert "evasion" not in f("closest_approach+walls")  # the eval CLI's evasion
    assert f("hocbf_distance")["evade_trigger"] == "condition"  # safe_set needs degree 1
    bad_labels = ("closest_approach+gamma1+walls", "closest_approach+predictive+walls")
    exclusive = ("closest_approach+condition+safe_set", "route+bearing+predictive")
    for bad in (*bad_labels, *exclusive, "closest_approach+equal+gamma1", "x+walls"):
        with pytest.raises(ConfigError, match="--variants"):
            f(bad)


def test_ablation_filter_walls(tmp_path):
    text = filter_walls.run(
        [
            "--agents",
            "3",
            "--trials",
            "1",
            "--episode-s",
            "130",
            "--controller",
            "rule",
            "--workers",
            "1",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    assert "| 3 | conformance_pct |" in text and "cbf_walls - cbf" in text
    assert json.loads((tmp_path / "cbf_walls" / "summary.json").read_text())["filter_walls"]
    assert not json.loads((tmp_path / "cbf" / "summary.json").read_text())["filter_walls"]
    assert run_cli(["report", str(tmp_path), "--format", "md"]) == 0
    md = (tmp_path / "report.md").read_text()
    assert "C% [cbf]" in md and "C% [cbf+walls]" in md


def test_ablation_curriculum_skips_without_checkpoints(tmp_path):
    assert curriculum.run(["--out", str(tmp_path)]).startswith("skipped")
