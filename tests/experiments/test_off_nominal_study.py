"""`experiments.ablations.off_nominal`: the study's arms, folders and table."""

from __future__ import annotations

import json

from experiments.ablations import off_nominal


def test_the_study_flies_both_arms_per_condition_and_sets_the_cbf_arms_evasion(tmp_path):
    text = off_nominal.run(
        [
            "--scenarios",
            "merge",
            "--conditions",
            "dropout",
            "--levels",
            "1",
            "--agents",
            "3",
            "--trials",
            "1",
            "--episode-s",
            "130",
            "--controller",
            "rule",
            "--evasion",
            "predictive",
            "--workers",
            "1",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    rows = [line for line in text.splitlines() if line.startswith("| merge |")]
    assert [r.split("|")[3].strip() for r in rows] == ["nominal", "dropout_1"]
    assert (tmp_path / "off_nominal.md").read_text() == text
    for label in ("nominal", "dropout_1"):
        none = json.loads((tmp_path / "merge" / label / "none" / "summary.json").read_text())
        cbf = json.loads((tmp_path / "merge" / label / "cbf" / "summary.json").read_text())
        assert none["filter"] == "none" and cbf["filter"] == "cbf"
        assert (cbf["evasion"], cbf["evade_trigger"]) == ("predictive", "safe_set")
        assert (none["evasion"], none["evade_trigger"]) == ("bearing", "condition")
        assert none["seed"] == cbf["seed"]
