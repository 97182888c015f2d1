import numpy as np
import pytest

from controllers.rule_based import RuleBasedController
from layered_atm import EnvConfig, Stack, load_network
from layered_atm.config import DynamicsConfig
from layered_atm.metrics import episode_metrics
from layered_atm.rollout import run_episode


@pytest.mark.parametrize("profile", ["paper", "authors_code"])
@pytest.mark.parametrize("route", [0, 2, 4])
def test_single_aircraft_completes_combined_routes_in_conformance(profile, route):
    dyn = DynamicsConfig.from_profile(profile)
    rec, _ = run_episode(
        load_network("combined"),
        Stack(RuleBasedController(dyn)),
        1,
        EnvConfig(dynamics=dyn, episode_s=500),
        seed=0,
        route_ids=np.array([route]),
    )
    m = episode_metrics(rec)
    assert m["completion_pct"] == 100.0
    assert m["conformance_pct"] == 100.0
    assert m["avg_speed_kt"] > (90.0 if profile == "paper" else 165.0)


def test_commands_within_limits_and_zero_for_inactive():
    dyn = DynamicsConfig()
    from layered_atm.sim import BatchedCorridorSim

    sim = BatchedCorridorSim(load_network("merge"), 6, 2, seed=0)
    obs = sim.reset(0)
    cmd = RuleBasedController(dyn).act(obs)
    assert np.all(np.abs(cmd[..., 0]) <= dyn.omega_max_radps)
    assert np.all((cmd[..., 1] >= dyn.a_min_mps2) & (cmd[..., 1] <= dyn.a_max_mps2))
    assert np.all(cmd[~obs.active] == 0.0)
