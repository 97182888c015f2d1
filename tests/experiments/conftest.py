"""Shared tiny eval runs (merge, 2-3 aircraft, 2 trials, rule-based controller)."""

from __future__ import annotations

import pytest
from exp_helpers import TINY, run_cli


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "merge_none"
    rc = run_cli(["eval", *TINY, "--filter", "none", "--workers", "1", "--out", str(out)])
    assert rc == 0
    return out


@pytest.fixture(scope="session")
def tiny_cbf_run(tiny_run):
    out = tiny_run.parent / "merge_cbf"
    rc = run_cli(
        [
            "eval",
            *TINY,
            "--agents",
            "3",
            "--trials",
            "1",
            "--filter",
            "cbf",
            "--workers",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    return out
