"""MVP conflict resolution (``safety.MVPFilter``): resolves scripted encounters, leaves a
conflict-free nominal unchanged, keeps the limits, rotation invariance, bad config, and
``--filter mvp`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from safety_encounters import SEP_M, aircraft, missed_now_received_before, simulate

from experiments import trials
from experiments.cli import main as cli_main
from experiments.trials import TrialSpec
from layered_atm.config import DynamicsConfig
from layered_atm.validation import ConfigError
from safety import (
    STATUS_INACTIVE,
    STATUS_NOMINAL,
    STATUS_SOLVED,
    CBFFilter,
    MVPConfig,
    MVPFilter,
)

PROFILES = ("paper", "authors_code")


def _world(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One episode of all aircraft in ``state (N, 4)``: (state (1,N,4), active (1,N))."""
    return state[None], np.ones((1, state.shape[0]), dtype=bool)


def _random_scene(seed: int, n: int, dyn: DynamicsConfig, half_m: float = 1500.0):
    rng = np.random.default_rng(seed)
    state = np.column_stack(
        (
            rng.uniform(-half_m, half_m, (n, 2)),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(dyn.v_min_mps, dyn.v_max_mps, n),
        )
    )
    nominal = np.column_stack(
        (
            rng.uniform(-dyn.omega_max_radps, dyn.omega_max_radps, n),
            rng.uniform(dyn.a_min_mps2, dyn.a_max_mps2, n),
        )
    )
    return state, nominal


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("start_m", (1000.0, 3000.0, 8000.0))
def test_head_on_is_resolved(profile, start_m):
    """Two aircraft head-on at 120 kt pass with the separation (exact between steps);
    without the filter they collide."""
    dyn = DynamicsConfig.from_profile(profile)
    state = np.array([aircraft(0, 0, 0, 120), aircraft(start_m, 0, np.pi, 120)])
    out = simulate(state, 200, dyn, filt=MVPFilter(MVPConfig(dynamics=dyn)))
    assert out["d_min"] >= SEP_M and out["intervened"] > 0
    assert simulate(state, 200, dyn)["d_min"] < 1.0


@pytest.mark.parametrize("profile", PROFILES)
def test_crossing_and_four_way_encounters_are_resolved(profile):
    dyn = DynamicsConfig.from_profile(profile)
    filt = MVPFilter(MVPConfig(dynamics=dyn))
    cross = np.array([aircraft(-3000, 0, 0, 150), aircraft(0, -3000, np.pi / 2, 150)])
    four = np.vstack((cross, [aircraft(3000, 0, np.pi, 150), aircraft(0, 3000, -np.pi / 2, 150)]))
    for state in (cross, four):
        assert simulate(state, 150, dyn, filt=filt)["d_min"] >= SEP_M


def test_no_conflict_returns_the_nominal_unchanged():
    """Far apart, or close on parallel tracks, or diverging: the nominal, bit for bit (also
    one outside the limits), status nominal, nothing counted."""
    filt = MVPFilter()
    state = np.array(
        [
            [0.0, 0.0, 0.0, 60.0],
            [0.0, 1000.0, 0.0, 60.0],  # parallel, 1 km abeam
            [-400.0, -300.0, np.pi, 70.0],  # behind, flying away
            [20000.0, 0.0, np.pi, 90.0],  # out of range
        ]
    )
    nominal = np.array([[0.05, 0.5], [-0.01, 0.2], [0.3, 9.0], [0.0, -1.0]])
    s, act = _world(state)
    safe, info = filt.filter_world(s, act, nominal[None], np.full((1, 4), 90.0))
    assert np.array_equal(safe[0], nominal)
    assert (info["status"] == STATUS_NOMINAL).all()
    assert not info["intervened_any"].any() and not info["infeasible"].any()


def test_inactive_aircraft_and_other_episodes_are_ignored():
    """Aircraft of another episode, or inactive ones, at the same place are no conflict."""
    filt = MVPFilter()
    state = np.zeros((2, 2, 4))
    state[:, 0] = [0.0, 0.0, 0.0, 60.0]
    state[:, 1] = [800.0, 0.0, np.pi, 60.0]
    state[1, 1, 0] = np.nan  # an inactive slot may hold anything
    active = np.array([[True, False], [True, False]])
    nominal = np.zeros((2, 2, 2))
    safe, info = filt.filter_world(state, active, nominal, np.full((2, 2), 90.0))
    assert np.array_equal(safe, nominal)
    assert (info["status"][:, 1] == STATUS_INACTIVE).all()
    assert (info["status"][:, 0] == STATUS_NOMINAL).all()


def test_info_has_the_cbf_filters_keys_and_shapes():
    state = np.array([[0.0, 0.0, 0.0, 60.0], [1500.0, 0.0, np.pi, 60.0]])
    s, act = _world(state)
    args = (s, act, np.zeros((1, 2, 2)), np.full((1, 2), 90.0))
    _, mvp = MVPFilter().filter_world(*args)
    _, cbf = CBFFilter().filter_world(*args)
    assert set(mvp) == set(cbf) - {"airspace_slack"}  # MVP has no airspace rows
    for key, val in cbf.items():
        if key == "airspace_slack":
            continue
        assert mvp[key].shape == val.shape and mvp[key].dtype.kind == val.dtype.kind, key
    assert (mvp["status"] == STATUS_SOLVED).all() and mvp["intervened"].all()
    assert (mvp["active_constraints"] == 1).all() and not mvp["infeasible"].any()


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("seed", range(4))
def test_resolution_respects_the_limits(profile, seed):
    """Dense random scenes: turn rate within omega_max, acceleration within [a_min, a_max]
    and the next speed within [v_min, v_max_i] (some aircraft with a 140 kt ceiling)."""
    dyn = DynamicsConfig.from_profile(profile)
    state, nominal = _random_scene(seed, 30, dyn)
    vmax = np.where(np.arange(30) % 3 == 0, 72.0, dyn.v_max_mps)
    state[:, 3] = np.minimum(state[:, 3], vmax)
    s, act = _world(state)
    safe, info = MVPFilter(MVPConfig(dynamics=dyn)).filter_world(s, act, nominal[None], vmax[None])
    u = safe[0][info["status"][0] == STATUS_SOLVED]
    st = state[info["status"][0] == STATUS_SOLVED]
    assert u.shape[0] > 5
    assert np.all(np.abs(u[:, 0]) <= dyn.omega_max_radps)
    assert np.all((u[:, 1] >= dyn.a_min_mps2) & (u[:, 1] <= dyn.a_max_mps2))
    v_next = st[:, 3] + dyn.dt_s * u[:, 1]
    vm = vmax[info["status"][0] == STATUS_SOLVED]
    assert np.all((v_next >= dyn.v_min_mps - 1e-9) & (v_next <= vm + 1e-9))


@pytest.mark.parametrize("seed", range(3))
def test_commands_are_invariant_to_rotating_and_translating_the_world(seed):
    dyn = DynamicsConfig()
    state, nominal = _random_scene(seed, 20, dyn)
    filt = MVPFilter()
    vmax = np.full((1, 20), dyn.v_max_mps)
    s, act = _world(state)
    base, info = filt.filter_world(s, act, nominal[None], vmax)
    assert (info["status"] == STATUS_SOLVED).sum() > 3
    phi = 0.7 + seed
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    moved = state.copy()
    moved[:, :2] = state[:, :2] @ rot.T + np.array([1234.5, -987.0])
    moved[:, 2] = state[:, 2] + phi
    s2, _ = _world(moved)
    turned, info2 = filt.filter_world(s2, act, nominal[None], vmax)
    assert np.array_equal(info["status"], info2["status"])
    assert np.allclose(turned, base, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"margin_factor": 0.9}, "margin_factor"),
        ({"lookahead_s": -1.0}, "lookahead_s"),
        ({"lookahead_s": 0.5}, "lookahead_s"),
        ({"lookahead_s": 60.0}, "sensing_range_km"),
        ({"sensing_range_km": 0.0}, "sensing_range_km"),
        ({"separation_km": float("nan")}, "separation_km"),
        ({"responsibility": 0.0}, "responsibility"),
        ({"head_on_m": 0.0}, "head_on_m"),
        ({"intervention_tol": -0.1}, "intervention_tol"),
    ],
)
def test_bad_config_errors_name_the_field(kw, match):
    with pytest.raises(ConfigError, match=match):
        MVPFilter(MVPConfig(**kw))


def test_filter_mvp_runs_end_to_end_through_eval(tmp_path):
    out = tmp_path / "mvp"
    argv = ["eval", "--scenario", "combined", "--agents", "4", "--trials", "1"]
    argv += ["--episode-s", "60", "--filter", "mvp", "--workers", "1", "--no-progress"]
    assert cli_main([*argv, "--out", str(out)]) == 0
    d = json.loads((out / "summary.json").read_text())
    assert d["filter"] == "mvp"
    assert d["results"]["4"]["filter_intervention_pct"]["mean"] is not None
    spec = TrialSpec(**json.loads((out / "trials" / "N004_t0000.json").read_text())["spec"])
    assert isinstance(trials.build_stack(spec, trials.env_config(spec)).safety_filter, MVPFilter)


def test_a_coasted_neighbour_is_resolved_with_a_widened_zone():
    """A neighbour missed this step but received 2 steps before is a conflict partner at
    its coasted state, its zone widened by e_k (:func:`safety.cbf_filter.manoeuvre_error_m`);
    without the receptions of the last steps it is absent."""
    from layered_atm.perception import SensedWorld

    dyn = DynamicsConfig.from_profile("paper")
    state, sensed, _ = missed_now_received_before(2)
    active = np.ones((1, 2), dtype=bool)
    nominal = np.zeros((1, 2, 2))
    vmax = np.full((1, 2), dyn.v_max_mps)
    filt = MVPFilter(MVPConfig(dynamics=dyn))
    _, info = filt.filter_world(state, active, nominal, vmax, sensed=sensed)
    assert info["active_constraints"][0, 0] == 1 and info["intervened"][0, 0]
    blind = SensedWorld(state, active, sensed.key, sensed.step, 0.5)
    safe, info = filt.filter_world(state, active, nominal, vmax, sensed=blind)
    assert info["active_constraints"][0, 0] == 0
    np.testing.assert_array_equal(safe[0, 0], nominal[0, 0])
