import dataclasses
import os
import stat

import numpy as np
import pytest

from experiments.trials import atomic_savez, atomic_write_text


def test_atomic_writes_replace_the_file_and_keep_the_usual_permissions(tmp_path):
    mask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.json", "1")
        atomic_write_text(tmp_path / "a.json", "2")
        atomic_savez(tmp_path / "b.npz", x=np.arange(3))
    finally:
        os.umask(mask)
    assert (tmp_path / "a.json").read_text() == "2"
    np.testing.assert_array_equal(np.load(tmp_path / "b.npz")["x"], np.arange(3))
    for name in ("a.json", "b.npz"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.npz"]  # no temp files


# ---------------------------------------------------------------------------- stochastic traffic
def _specs(traffic, trials=3, **kw):
    from experiments.trials import TrialSpec, trial_seed

    base = dict(
        scenario="merge",
        agents=20,
        controller="rule",
        filter="none",
        episode_s=350.0,
        traffic=traffic,
    )
    base.update(kw)
    return [
        TrialSpec(trial=t, seed=trial_seed(0, base["agents"], t), **base) for t in range(trials)
    ]


def _numbers(res):
    return {k: res[k] for k in ("row", "routes", "corridors")}


def test_trials_differ_under_stochastic_traffic_and_repeat_under_deterministic():
    from experiments.trials import run_group

    det = [r["row"] for r in run_group(_specs("deterministic"))]
    assert det[0] == det[1] == det[2]  # one episode three times
    sto = run_group(_specs("stochastic"))
    for metric in ("min_separation_km", "avg_speed_kt"):
        values = [r["row"][metric] for r in sto]
        assert len(set(values)) == 3, (metric, values)
    again = run_group(_specs("stochastic"))  # the seeds reproduce them
    assert [_numbers(r) for r in again] == [_numbers(r) for r in sto]


@pytest.mark.parametrize("controller", ["rule", "marl"])
def test_lockstep_trials_equal_trials_run_one_at_a_time(controller):
    import dataclasses

    from experiments.trials import run_group, run_trial

    specs = _specs(
        "stochastic",
        trials=4,
        agents=6,
        episode_s=200.0,
        controller=controller,
        filter="cbf",
        num_slow=2,
    )
    # trials of one group may differ in their filter, slow aircraft and NMAC distance
    specs[1] = dataclasses.replace(specs[1], filter="none", num_slow=0)
    specs[2] = dataclasses.replace(specs[2], filter_walls=True, nmac_km=0.2)
    together = run_group(specs)
    for spec, res in zip(specs, together, strict=True):
        assert _numbers(run_trial(spec)) == _numbers(res), spec.key
    assert together[0]["row"] != together[1]["row"]
    assert together[1]["row"]["filter_intervention_pct"] == 0.0
    # a different companion does not change a trial either
    assert _numbers(run_group([specs[3], specs[1]])[1]) == _numbers(together[1])


def test_lockstep_chunks_cover_each_trial_once_and_split_for_the_workers():
    from experiments import trials

    a = _specs("stochastic", trials=7)
    b = _specs("stochastic", trials=5, agents=10)
    c = [dataclasses.replace(s, filter="cbf", num_slow=3) for s in a[:2]]
    items = [(s, "A") for s in a + b] + [(s, "B") for s in c]
    chunks = trials.lockstep_chunks(items, workers=1)
    assert [len(ch) for ch in chunks] == [9, 5]  # largest first; A and B fly together
    assert {d for _, d in chunks[0]} == {"A", "B"}
    for ch in chunks:
        assert len({trials.group_key(s) for s, _ in ch}) == 1
    other = [dataclasses.replace(s, traffic="deterministic") for s in a]
    assert len(trials.lockstep_chunks([(s, None) for s in a + other])) == 2
    split = trials.lockstep_chunks([(s, "A") for s in a], workers=3)
    assert sorted(len(ch) for ch in split) == [2, 2, 3]
    flat = sorted((s.trial, d) for ch in split for s, d in ch)
    assert flat == [(s.trial, "A") for s in a]
    long = _specs("stochastic", trials=60, agents=40, episode_s=1000.0)
    sizes = [len(ch) for ch in trials.lockstep_chunks([(s, None) for s in long])]
    assert sum(sizes) == 60 and max(sizes) * 40 * 1000 <= trials.LOCKSTEP_MAX_AIRCRAFT_STEPS
