"""`reproduce`'s figures and report, `report` on a reproduce folder, figure names of `plot`,
and the reproduced-tables document (`python -m experiments.reproduction_doc`), on tiny
reproduce folders (rule-based controller, one trial)."""

from __future__ import annotations

import json
import re
import shlex
import shutil

import pytest
from exp_helpers import run_cli

from experiments import reproduction_doc

TINY_REPRODUCE = [
    "--quick",
    "--trials",
    "1",
    "--controller",
    "rule",
    "--workers",
    "1",
    "--no-progress",
]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """The combined network at 2 aircraft, both filters and traffic mixes, with figures."""
    out = tmp_path_factory.mktemp("repro") / "paper"
    assert (
        run_cli(
            [
                "reproduce",
                *TINY_REPRODUCE,
                "--out",
                str(out),
                "--scenarios",
                "combined",
                "--agents",
                "2",
            ]
        )
        == 0
    )
    return out


@pytest.fixture(scope="module")
def authors_run(tmp_path_factory):
    """merge and combined at 10 aircraft (the paper's numbers exist), authors_code
    dynamics, queued spawn, no figures."""
    out = tmp_path_factory.mktemp("repro") / "authors"
    assert (
        run_cli(
            [
                "reproduce",
                *TINY_REPRODUCE,
                "--out",
                str(out),
                "--scenarios",
                "merge",
                "combined",
                "--agents",
                "10",
                "--dynamics",
                "authors_code",
                "--spawn",
                "queue",
                "--no-plots",
            ]
        )
        == 0
    )
    return out


def links(md):
    return re.findall(r"\]\(([^)]+)\)", md)


# ---------------------------------------------------------------------------- reproduce
def test_reproduce_names_every_figure_after_its_run(paper_run):
    names = sorted(p.name for p in (paper_run / "figures").iterdir())
    expected = [
        f"combined_N002_rule_{f}_{fleet}_t0000_{kind}.png"
        for f in ("none", "cbf")
        for fleet in ("hom", "het1")
        for kind in ("traj", "heatmap", "throughput")
    ]
    expected += [
        f"combined_N002_rule_none-vs-cbf_{fleet}_t0000_throughput.png" for fleet in ("hom", "het1")
    ]
    expected.append("combined_N002_rule_none_hom_t0000.gif")  # the paper's setting only
    assert names == sorted(expected)
    index = json.loads((paper_run / "figures.json").read_text())
    assert sorted(f["file"] for f in index["figures"]) == sorted(f"figures/{n}" for n in names)
    both = [f for f in index["figures"] if f["kind"] == "throughput_filters"]
    assert [f["filters"] for f in both] == [["none", "cbf"]] * 2


def test_report_rewrites_the_whole_reproduce_report(paper_run, tmp_path):
    md = (paper_run / "report.md").read_text()
    tex = (paper_run / "report.tex").read_text()
    for part in (
        "**Table VI:** Performance metrics for the combined corridor network",
        "**Table A1 (ours):**",
        "## Figures",
        "### Fig. 7 (paper)",
        "### Fig. 8 (paper)",
        "none-vs-cbf_hom_t0000_throughput.png",
        "### Every figure (ours)",
        "## Timing",
        "(--quick)",
    ):
        assert part in md, part
    assert all((paper_run / link).is_file() for link in links(md))
    assert run_cli(["report", str(paper_run)]) == 0
    assert (paper_run / "report.md").read_text() == md
    assert (paper_run / "report.tex").read_text() == tex
    # written elsewhere, the report links to the same figures
    out = tmp_path / "elsewhere" / "rep"
    assert run_cli(["report", str(paper_run), "--out", str(out), "--format", "md"]) == 0
    moved = (out.parent / "rep.md").read_text()
    assert len(links(moved)) == len(links(md))
    assert all((out.parent / link).is_file() for link in links(moved))


def test_report_skips_a_bad_figure_index_or_timing(paper_run, tmp_path, capsys):
    d = tmp_path / "copy"
    shutil.copytree(paper_run, d)
    missing = d / "figures" / "combined_N002_rule_cbf_hom_t0000_traj.png"
    missing.unlink()
    assert run_cli(["report", str(d), "--format", "md"]) == 0
    err = capsys.readouterr().err
    assert f"warning: skipping {missing}: listed in figures.json but missing" in err
    assert missing.name not in (d / "report.md").read_text()
    (d / "figures.json").write_text('{"version": 1, "figures": [{"file": 3}]}')
    (d / "timing.json").write_text("{")
    assert run_cli(["report", str(d), "--format", "md"]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and all(ln.startswith("warning: skipping ") for ln in lines)
    assert str(d / "figures.json") in lines[0] and "figure 0: file" in lines[0]
    assert str(d / "timing.json") in lines[1] and "not valid JSON" in lines[1]
    md = (d / "report.md").read_text()
    assert "## Figures" not in md and "## Timing" not in md and "**Table VI:**" in md


# ---------------------------------------------------------------------------- plot
def test_plot_puts_filters_side_by_side_and_keeps_clashing_runs_apart(
    tiny_run, tiny_cbf_run, tmp_path
):
    out = tmp_path / "figs"
    assert run_cli(["plot", str(tiny_run.parent), "--out", str(out), "--gif", "none"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "merge_N003_rule_none-vs-cbf_hom_t0000_throughput.png" in names
    assert {
        "merge_N002_rule_none_hom_t0000_traj.png",
        "merge_N003_rule_cbf_hom_t0000_traj.png",
        "merge_N003_rule_none_hom_t0000_traj.png",
    } <= set(names)
    assert len(names) == 10  # 3 episodes x 3 kinds + 1 side by side
    # two eval folders of the same run: their folder names tell them apart
    root = tmp_path / "twice"
    for k in ("a", "b"):
        shutil.copytree(tiny_run, root / k / "merge", ignore=shutil.ignore_patterns("report.*"))
        for ep in (root / k / "merge" / "episodes").glob("N003*"):
            ep.unlink()
    assert run_cli(["plot", str(root), "--out", str(tmp_path / "f2"), "--gif", "none"]) == 0
    assert sorted(p.name for p in (tmp_path / "f2").iterdir()) == sorted(
        f"merge_N002_rule_none_hom_t0000_{k}-merge_{kind}.png"
        for k in ("a", "b")
        for kind in ("traj", "heatmap", "throughput")
    )


# ---------------------------------------------------------------------------- the document
def test_reproduction_doc_side_by_side_with_the_paper(paper_run, authors_run, tmp_path, capsys):
    out = tmp_path / "docs" / "reproduction.md"
    argv = [str(paper_run), str(authors_run), "--out", str(out)]
    assert reproduction_doc.main(argv) == 0
    assert capsys.readouterr().out == f"wrote {out}\n"
    doc = out.read_text()
    paper_cmd = (
        f"layered-atm reproduce --out {paper_run} --quick --agents 2 --trials 1 "
        "--scenarios combined --controller rule --dynamics paper --spawn metered"
    )
    authors_cmd = (
        f"layered-atm reproduce --out {authors_run} --quick --agents 10 --trials 1 "
        "--scenarios merge combined --controller rule --dynamics authors_code "
        "--spawn queue"
    )
    doc_cmd = f"python -m experiments.reproduction_doc {paper_run} {authors_run} --out {out}"
    for part in (
        paper_cmd,
        authors_cmd,
        doc_cmd,
        "**Built from `--quick` runs**",
        "**Table II:** Parameters used for evaluation.",
        "**Table III:** Performance metrics for the single-merge corridor scenario.",
        "**Table VI:** Performance metrics for the combined corridor network scenario.",
        "| 10 | paper | none | 50 | 99 | 99 | 173.4 | 1.25 |",  # merge, Table III
        "| 10 | paper | none | 50 | 98 | 99 | 171.4 | 3.7 |",  # combined, Table VI
        "| 10 | authors_code dynamics, queue spawn | none | 1 |",
        "| 2 | paper dynamics, metered spawn | none | 1 |",
        "| 10 | paper (no filter) | none | 50 | 99 | 99 | 173.4 | 1.25 |",
        "| 10 | authors_code dynamics, queue spawn | cbf | 1 |",
        "merge, heterogeneous traffic (3 of 10 aircraft at 140 kt)",
        "| 10 | paper (homogeneous) | none |",
        "the paper's Table VII (40 aircraft",
    ):
        assert part in doc, part
    paper_table = doc.split("**Table III:**")[1].split("**Table")[0]
    assert "| cbf |" not in paper_table and "| 10 | paper | none |" in paper_table
    assert re.findall(r"\*\*Table (A\d+) \(ours\)", doc) == [f"A{k}" for k in range(1, 6)]
    # the recorded command makes the same folder: rerun, nothing is left to run
    assert run_cli(shlex.split(authors_cmd)[1:] + ["--no-plots"]) == 0
    assert json.loads((authors_run / "timing.json").read_text())["trials_run"] == 0


def test_reproduction_doc_refuses_bad_inputs_on_one_line(paper_run, authors_run, tmp_path, capsys):
    prog = "python -m experiments.reproduction_doc: error: "
    mixed = tmp_path / "mixed"
    for run in (paper_run, authors_run):
        shutil.copytree(
            run / "combined_hom_none", mixed / run.name, ignore=shutil.ignore_patterns("episodes")
        )
    cases = [
        ([str(tmp_path / "nothing")], "no such folder"),
        ([str(paper_run), str(paper_run)], "given twice"),
        ([str(paper_run), "--out", str(tmp_path)], "is a folder"),
        ([str(mixed)], "several settings (dynamics, spawn differ)"),
    ]
    for argv, why in cases:
        with pytest.raises(SystemExit) as exc:
            reproduction_doc.main(
                argv if "--out" in argv else [*argv, "--out", str(tmp_path / "d.md")]
            )
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.startswith(prog) and err.count("\n") == 1, err
        assert why in err
    assert not (tmp_path / "d.md").exists()


def test_reproduction_doc_reads_folders_from_before_the_decay_rate_was_recorded(
    paper_run, tmp_path
):
    """A reproduce folder written before ``filter_gamma`` was recorded flew the CBF runs
    at gamma 0.6: the doc keeps their rows and its command says ``--filter-gamma 0.6``."""
    import shutil

    old = tmp_path / "old"
    shutil.copytree(paper_run, old)
    for p in old.rglob("summary.json"):
        s = json.loads(p.read_text())
        s.pop("filter_gamma", None)
        p.write_text(json.dumps(s))
    out = tmp_path / "reproduction.md"
    assert reproduction_doc.main([str(old), "--out", str(out)]) == 0
    doc = out.read_text()
    assert "--dynamics paper --spawn metered --filter-gamma 0.6" in doc
    assert "| 2 | paper dynamics, metered spawn | cbf | 1 |" in doc
