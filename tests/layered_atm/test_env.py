import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from layered_atm.config import EnvConfig
from layered_atm.env import CorridorEnv
from layered_atm.rewards import TERMS
from layered_atm.validation import ConfigError


@pytest.mark.parametrize("network", ["single", "merge", "split_merge"])
def test_parallel_api(network):
    env = CorridorEnv(network, num_agents=4, seed=0, config=EnvConfig(episode_s=120))
    parallel_api_test(env, num_cycles=200)


def test_same_seed_same_episode_and_reward_terms_logged():
    def run():
        env = CorridorEnv("merge", num_agents=3, seed=5)
        obs, _ = env.reset(seed=5)
        trace = []
        for _ in range(30):
            acts = {a: np.array([0.01, 1.0]) for a in env.agents}
            obs, rew, term, trunc, info = env.step(acts)
            trace.append(sorted((k, v["vector"].tobytes(), rew[k]) for k, v in obs.items()))
        return trace, info

    (t1, info), (t2, _) = run(), run()
    assert t1 == t2
    some = next(iter(info.values()))
    assert {f"reward/{k}" for k in TERMS} <= set(some)


def test_render_rgb_array():
    env = CorridorEnv("merge", num_agents=2, seed=0, render_mode="rgb_array")
    env.reset()
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    with pytest.raises(ConfigError, match="render_mode"):
        CorridorEnv("merge", render_mode="human")


def test_bad_action_names_and_shapes():
    env = CorridorEnv("single", num_agents=2, seed=0)
    env.reset()
    with pytest.raises(ConfigError, match="not in the episode"):
        env.step({"aircraft_9": np.zeros(2)})
    with pytest.raises(ConfigError, match="shape"):
        env.step({"aircraft_0": np.zeros(3)})


def test_corridor_env_importable_from_package_top_level():
    import layered_atm
    from layered_atm import CorridorEnv as TopLevel

    assert TopLevel is CorridorEnv
    assert "CorridorEnv" in layered_atm.__all__
    env = layered_atm.CorridorEnv("merge", num_agents=2, seed=3)
    obs, _ = env.reset(seed=3)
    assert set(obs) <= set(env.possible_agents)
