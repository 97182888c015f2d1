"""The explanation of losses of separation (experiments.conflict_cases) on scripted
encounters whose answers follow from the kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.conflict_cases import cases, main
from experiments.trials import TrialSpec, save_episode
from layered_atm.config import DynamicsConfig
from layered_atm.metrics import EpisodeRecord

DYN = DynamicsConfig.from_profile("paper")  # a in [-1, 2] m/s^2, 0.075 rad/s


def record(p0: np.ndarray, vel: np.ndarray, steps: int, noncoop: int = 1) -> EpisodeRecord:
    """Two aircraft in straight flight from ``p0 (2, 2)`` at ``vel (2, 2)`` (m, m/s)."""
    t = np.arange(1, steps + 1)[:, None, None]
    pos = p0[None] + t * vel[None]
    z = np.zeros((steps, 2))
    return EpisodeRecord(
        dt_s=1.0, pos=pos, speed=np.hypot(vel[:, 0], vel[:, 1])[None].repeat(steps, 0),
        active=np.ones((steps, 2), dtype=bool), phase=z.astype(np.int8), inside=z.astype(bool),
        leg=z.astype(np.int64), los_sampled=z.astype(bool), los_exact=z.astype(bool),
        min_dist_exact_m=z, spawn_step=np.zeros(2, dtype=np.int64),
        finish_step=np.full(2, -1), route_id=np.zeros(2, dtype=np.int64),
        v_max_mps=np.full(2, DYN.v_max_mps), route_length_m=np.full(2, 1e4),
        spawn_pos=p0.copy(), noncooperative=np.arange(2) == noncoop,
    )  # fmt: skip


def test_overtaken_from_behind_with_time_to_speed_up_is_avoidable_by_speed():
    """A non-cooperative aircraft 1 km behind closing at 30 m/s: the straight-flight
    conflict (closest approach over 20 s below 150 m) starts when the gap is below 750 m
    (step 9), the loss at 28.3 s; accelerating at 2 m/s^2 from 60 m/s from the onset
    closes only 225 m more, so speed alone keeps the separation."""
    rec = record(np.array([[0.0, 0.0], [-1000.0, 0.0]]), np.array([[60.0, 0.0], [90.0, 0.0]]), 60)
    (row,) = cases(rec, DYN)
    assert (row["cooperative"], row["other"]) == (0, 1)
    assert row["geometry"] == "from behind"
    assert row["t_los_s"] == 28.0 and row["warning_s"] == 19.0
    assert row["closing_mps"] == pytest.approx(30.0)
    assert row["min_sep_km"] < 0.15 and row["speed_alone_km"] > 0.45
    assert row["verdict"] == "speed"


def test_a_head_on_seen_three_seconds_ahead_is_unavoidable():
    """Head-on at 150 m/s closing from 600 m: no constant full-limit manoeuvre of the
    cooperative aircraft opens 150 m in the 3 s left."""
    rec = record(np.array([[0.0, 0.0], [600.0, 0.0]]), np.array([[60.0, 0.0], [-90.0, 0.0]]), 20)
    (row,) = cases(rec, DYN)
    assert row["geometry"] == "head-on" and row["warning_s"] <= 4.0
    assert row["speed_alone_km"] < 0.15 and row["turn_alone_km"] < 0.15
    assert row["verdict"] == "none"


def test_pairs_of_cooperative_aircraft_only_with_all(tmp_path, capsys):
    rec = record(np.array([[0.0, 0.0], [-1000.0, 0.0]]), np.array([[60.0, 0.0], [90.0, 0.0]]), 60)
    rec.noncooperative = None
    assert cases(rec, DYN) == []
    assert len(cases(rec, DYN, "all")) == 1
    run = tmp_path / "run"
    (run / "episodes").mkdir(parents=True)
    spec = TrialSpec(scenario="merge", agents=2, trial=0, seed=0)
    save_episode(run / "episodes" / "N002_t0000.npz", rec, spec)
    assert main([str(run), "--pairs", "all", "--out", str(tmp_path / "c.md")]) == 0
    assert "1 cases: 1 avoidable alone by speed" in capsys.readouterr().out
    assert main([str(tmp_path)]) == 2
    assert "no saved episodes" in capsys.readouterr().err
