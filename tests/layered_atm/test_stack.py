import numpy as np

from controllers.rule_based import RuleBasedController
from layered_atm import EnvConfig, Stack, load_network
from layered_atm.config import DynamicsConfig
from layered_atm.metrics import episode_metrics
from layered_atm.rollout import run_episode
from layered_atm.sim import BatchedCorridorSim
from safety import CBFConfig, CBFFilter


def test_stack_without_filter_returns_the_policy_command():
    sim = BatchedCorridorSim(load_network("merge"), 4, 2, seed=0)
    obs = sim.reset(0)
    policy = RuleBasedController()
    stack = Stack(policy)
    np.testing.assert_array_equal(stack.act(obs), policy.act(obs))
    assert stack.last_filter_info is None


def test_filter_in_the_stack_cuts_loss_of_separation_on_a_congested_merge():
    dyn = DynamicsConfig.from_profile("paper")
    net = load_network("merge")
    cfg = EnvConfig(dynamics=dyn, episode_s=240, metering_interval_s=8.0)
    plain, _ = run_episode(net, Stack(RuleBasedController(dyn)), 14, cfg, seed=1)
    filt = CBFFilter(CBFConfig(dynamics=dyn))
    safe, log = run_episode(net, Stack(RuleBasedController(dyn), filt), 14, cfg, seed=1)
    m_plain, m_safe = episode_metrics(plain), episode_metrics(safe)
    assert m_plain["intervention_exact_pct"] > 2.0  # the congested nominal flow does lose it
    assert m_safe["intervention_exact_pct"] < 0.5 * m_plain["intervention_exact_pct"]
    assert log.summary()["filter_intervention_pct"] > 0.0
