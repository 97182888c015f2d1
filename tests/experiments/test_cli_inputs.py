"""Bad input to the command line: exit code 2 and one line naming the input, never a
traceback; nothing left behind by a refused run; Ctrl-C and a killed parent handled."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from exp_helpers import TINY, run_cli

from experiments import cli, evaluate
from experiments.trials import trial_seed
from layered_atm.validation import ConfigError


def one_error_line(capsys, fragment: str) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert fragment in lines[0], err
    return lines[0]


# ---------------------------------------------------------------------------- --out
@pytest.mark.parametrize(
    "argv",
    [
        ["eval", *TINY],
        ["reproduce", "--quick"],
        ["train", "--config", "configs/train_default.yaml"],
        ["plot", "some_run"],
    ],
)
def test_out_that_is_an_existing_file_is_refused(tmp_path, capsys, argv):
    target = tmp_path / "taken.txt"
    target.write_text("mine\n")
    assert run_cli([*argv, "--out", str(target)]) == 2
    one_error_line(capsys, "is an existing file")
    assert target.read_text() == "mine\n"
    assert run_cli([*argv, "--out", str(target / "sub")]) == 2
    one_error_line(capsys, "lies under the file")


def test_out_in_a_folder_without_write_permission_is_refused(tmp_path, capsys, monkeypatch):
    # (the tests may run as root, which writes anywhere: the permission check is simulated)
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == tmp_path else real(p, m))
    assert run_cli(["eval", *TINY, "--out", str(tmp_path / "run")]) == 2
    one_error_line(capsys, "no permission to write")
    assert not (tmp_path / "run").exists()


def test_an_os_error_while_writing_is_one_line(tmp_path, capsys, monkeypatch):
    def denied(*_a, **_k):
        raise PermissionError(13, "Permission denied", str(tmp_path / "run" / "run.json"))

    monkeypatch.setattr(evaluate, "atomic_write_text", denied)
    assert run_cli(["eval", *TINY, "--out", str(tmp_path / "run")]) == 2
    one_error_line(capsys, "Permission denied")


def test_check_output_location_for_a_report_prefix(tmp_path):
    cli.check_output_location(tmp_path / "report", "prefix")
    with pytest.raises(ConfigError, match="is a folder"):
        cli.check_output_location(tmp_path, "prefix")


# ---------------------------------------------------------------------------- input files
def test_network_file_without_read_permission(tmp_path, capsys, monkeypatch):
    net = tmp_path / "net.yaml"
    net.write_text("name: x\n")
    real = Path.read_text

    def read_text(self, *a, **k):
        if self == net:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "read_text", read_text)
    assert run_cli(["eval", "--scenario", str(net), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, f"network {str(net)!r}: no permission to read")


def test_directory_as_config(tmp_path, capsys):
    assert run_cli(["train", "--config", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "is a directory")


def test_yaml_alias_bomb_is_refused_at_once(tmp_path, capsys):
    lines = ["name: lol", 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 9):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
    lines.append("corridors: *i")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    assert bomb.stat().st_size < 600
    t0 = time.perf_counter()
    assert run_cli(["eval", "--scenario", str(bomb), "--out", str(tmp_path / "o")]) == 2
    assert time.perf_counter() - t0 < 5.0
    one_error_line(capsys, "anchors (&a) are not accepted")
    cfg = tmp_path / "train.yaml"
    cfg.write_text("lr: &x 0.001\nbc_lr: *x\n")
    assert run_cli(["train", "--config", str(cfg), "--out", str(tmp_path / "t")]) == 2
    one_error_line(capsys, "not accepted")


# ---------------------------------------------------------------------------- flags
def test_agents_beyond_memory_are_refused_with_the_number(tmp_path, capsys):
    assert (
        run_cli(
            [
                "eval",
                "--scenario",
                "merge",
                "--agents",
                "1000000",
                "--controller",
                "rule",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    line = one_error_line(capsys, "--agents 1000000")
    assert "GiB of memory" in line
    assert not (tmp_path / "o").exists()


def test_memory_estimate_grows_with_pairs_and_steps():
    small = evaluate.estimate_trial_bytes(40, 600)
    assert small < 2**30
    assert evaluate.estimate_trial_bytes(10**6, 600) > 10**13
    assert evaluate.estimate_trial_bytes(40, 1200) > small


def test_whole_seed_is_used_and_negative_seeds_refused(tmp_path, capsys):
    assert trial_seed(2**70, 10, 0) != trial_seed(0, 10, 0)
    assert trial_seed(2**32, 10, 0) != trial_seed(0, 10, 0)
    # seeds that fit in 32 bits keep the values they always had
    assert trial_seed(5, 10, 3) == 39449039
    # a high word cannot alias another (agents, trial)
    assert trial_seed((40 << 32) + 5, 10, 0) != trial_seed(5, 40, 10)
    assert run_cli(["eval", *TINY, "--seed", "-1", "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "--seed -1")
    assert run_cli(["reproduce", "--quick", "--seed", "-1", "--out", str(tmp_path / "r")]) == 2
    one_error_line(capsys, "--seed -1")


def test_reproduce_refuses_zero_trials(tmp_path, capsys):
    assert run_cli(["reproduce", "--trials", "0", "--out", str(tmp_path / "r")]) == 2
    one_error_line(capsys, "--trials 0")
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------- run folders
def test_corrupt_run_json_is_refused_not_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "run.json").write_text('{"scenario": "mer')
    (out / "trials").mkdir()
    (out / "trials" / "N002_t0000.json").write_text("{}")
    assert run_cli(["eval", *TINY, "--out", str(out)]) == 2
    one_error_line(capsys, "corrupt")
    assert (out / "run.json").read_text() == '{"scenario": "mer'
    assert not (out / "summary.json").exists()


def test_a_refused_run_leaves_nothing_behind(tmp_path, capsys):
    out = tmp_path / "new"
    assert run_cli(["eval", *TINY, "--nmac-km", "0", "--out", str(out)]) == 2
    capsys.readouterr()
    assert not out.exists()


def test_ctrl_c_exits_130_with_one_line(tmp_path, capsys, monkeypatch):
    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate, "run_trials", interrupted)
    assert run_cli(["eval", *TINY, "--out", str(tmp_path / "o")]) == 130
    one_error_line(capsys, "interrupted; rerun the same command to resume")


# ---------------------------------------------------------------------------- degenerate traffic
def test_coinciding_entries_are_warned_and_infeasible_steps_shown(tmp_path, capsys):
    net = tmp_path / "dup.yaml"
    net.write_text(
        "name: dup\ncorridors:\n  - {id: A, entry: [0, 0], exit: [2, 0]}\n"
        "  - {id: B, entry: [0, 0], exit: [2, 0]}\nroutes: [[A], [B]]\n"
    )
    out = tmp_path / "o"
    rc = run_cli(
        [
            "eval",
            "--scenario",
            str(net),
            "--agents",
            "2",
            "--trials",
            "1",
            "--spawn",
            "queue",
            "--traffic",
            "deterministic",
            "--controller",
            "rule",
            "--episode-s",
            "60",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    cap = capsys.readouterr()
    assert "warning: dup: entry corridors A and B coincide" in cap.err
    assert "filter mod%" in cap.out and "infeas%" in cap.out and "filter I%" not in cap.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["network_warnings"] and "coincide" in summary["network_warnings"][0]
    assert summary["results"]["2"]["filter_infeasible_pct"]["mean"] > 50.0
    # the two aircraft stay coincident (identical commands): in conflict all their flight
    assert summary["results"]["2"]["intervention_flight_pct"]["mean"] == 100.0


# ---------------------------------------------------------------------------- processes
def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _start_pool_eval(tmp_path: Path) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "experiments.cli",
        "eval",
        "--scenario",
        "combined",
        "--agents",
        "60",
        "--trials",
        "50",
        "--controller",
        "rule",
        "--filter",
        "none",
        "--workers",
        "2",
        "--no-progress",
        "--out",
        str(tmp_path / "o"),
    ]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
        # a run started from a background job inherits SIGINT ignored; a user's terminal
        # delivers Ctrl-C, so the run under test gets the default disposition
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _wait_for_workers(proc: subprocess.Popen, n: int, timeout_s: float = 60.0) -> set[int]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        kids = {p for p in _descendants(proc.pid) if _alive(p)}
        if len(kids) >= n + 1:  # the forkserver (or resource tracker) and the workers
            time.sleep(1.0)
            return {p for p in _descendants(proc.pid) if _alive(p)}
        time.sleep(0.2)
    raise AssertionError("the pool did not start")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_workers_exit_when_the_parent_is_killed(tmp_path):
    proc = _start_pool_eval(tmp_path)
    kids = _wait_for_workers(proc, 2)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.kill()
    proc.wait(timeout=10)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 15 and any(_alive(p) for p in kids):
        time.sleep(0.2)
    assert not any(_alive(p) for p in kids)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_stops_the_pool_without_a_traceback(tmp_path):
    proc = _start_pool_eval(tmp_path)
    kids = _wait_for_workers(proc, 2)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert "interrupted; rerun the same command to resume" in err
    t0 = time.monotonic()
    while time.monotonic() - t0 < 10 and any(_alive(p) for p in kids):
        time.sleep(0.2)
    assert not any(_alive(p) for p in kids)
