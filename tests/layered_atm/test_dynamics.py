import numpy as np
import pytest

from layered_atm.config import DynamicsConfig
from layered_atm.dynamics import check_action, step_dynamics, wrap_angle
from layered_atm.units import KT_TO_MPS
from layered_atm.validation import ConfigError


@pytest.mark.parametrize("profile", ["paper", "authors_code"])
def test_limits_hold_under_random_commands(profile):
    dyn = DynamicsConfig.from_profile(profile)
    rng = np.random.default_rng(0)
    state = np.zeros((64, 8, 4))
    state[..., 2] = rng.uniform(-np.pi, np.pi, (64, 8))
    state[..., 3] = rng.uniform(dyn.v_min_mps, dyn.v_max_mps, (64, 8))
    v_max = np.where(rng.random((64, 8)) < 0.3, 140 * KT_TO_MPS, dyn.v_max_mps)
    state[..., 3] = np.minimum(state[..., 3], v_max)
    for _ in range(50):
        action = rng.normal(0, 20, (64, 8, 2))
        new = step_dynamics(state, action, dyn, v_max)
        dtheta = wrap_angle(new[..., 2] - state[..., 2])
        dv = new[..., 3] - state[..., 3]
        assert np.all(np.abs(dtheta) <= dyn.omega_max_radps * dyn.dt_s + 1e-12)
        assert np.all(dv <= dyn.a_max_mps2 * dyn.dt_s + 1e-12)
        assert np.all(dv >= dyn.a_min_mps2 * dyn.dt_s - 1e-12)
        assert np.all(new[..., 3] >= dyn.v_min_mps - 1e-12)
        assert np.all(new[..., 3] <= v_max + 1e-12)
        assert np.all((new[..., 2] >= -np.pi) & (new[..., 2] < np.pi))
        state = new


def test_profiles_match_table_one_and_authors_code():
    paper = DynamicsConfig.from_profile("paper")
    assert (paper.omega_max_radps, paper.a_min_mps2, paper.a_max_mps2) == (0.075, -1.0, 2.0)
    assert paper.v_min_mps == pytest.approx(60 * 0.514444, rel=1e-5)
    auth = DynamicsConfig.from_profile("authors_code")
    assert (auth.omega_max_radps, auth.a_min_mps2, auth.a_max_mps2) == (0.375, -5.0, 10.0)
    with pytest.raises(ConfigError, match="profile"):
        DynamicsConfig.from_profile("fast")


def test_forward_euler_moves_on_old_heading_and_speed():
    dyn = DynamicsConfig()
    s = np.array([[[0.0, 0.0, np.pi / 2, 50.0]]])
    new = step_dynamics(s, np.array([[[0.05, 1.0]]]), dyn, np.array([[dyn.v_max_mps]]))
    np.testing.assert_allclose(new[0, 0], [0.0, 50.0, np.pi / 2 + 0.05, 51.0], atol=1e-12)


def test_nan_or_misshaped_commands_are_rejected():
    with pytest.raises(ConfigError, match="NaN or infinite"):
        check_action(np.array([[[np.nan, 0.0]]]), (1, 1, 2))
    with pytest.raises(ConfigError, match="shape"):
        check_action(np.zeros((1, 2)), (1, 1, 2))
