"""The training environment's groups of episodes (controllers.training_env)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from controllers.train import train
from controllers.train_config import GROUP_SEED_OFFSET, TrainConfig
from controllers.training_env import MixedSim
from layered_atm.validation import ConfigError
from tests.controllers.test_train import tiny_config

ROOT = Path(__file__).resolve().parents[2]

OFF_NOMINAL = {
    "share": 0.5,
    "perception": {"position_noise_m": 20.0, "dropout": 0.1},
    "wind": {"speed_kt": 10.0, "speed_spread_kt": 10.0, "from_deg_spread": 180.0},
    "noncooperative": {"count": 1, "episode_share": 1.0},
}


def test_nominal_run_has_the_dense_and_plain_groups_only():
    cfg = tiny_config(dense_share=0.25)
    (dense, nd, o1), (plain, npl, o2) = cfg.env_groups
    assert (nd, npl, o1, o2) == (4, 12, 0, GROUP_SEED_OFFSET)
    assert dense == cfg.env and plain == cfg.plain_env
    assert not dense.off_nominal and not plain.off_nominal


def test_off_nominal_share_splits_each_randomization():
    cfg = tiny_config(dense_share=0.5, off_nominal=OFF_NOMINAL)
    groups = cfg.env_groups
    assert [n for _, n, _ in groups] == [4, 4, 4, 4]
    assert [o for _, _, o in groups] == [GROUP_SEED_OFFSET * k for k in range(4)]
    assert [g[0].off_nominal for g in groups] == [False, False, True, True]
    assert groups[2][0].single == cfg.env.single and groups[3][0].single == cfg.plain_single
    assert groups[3][0].perception.position_noise_m == 20.0
    assert groups[3][0].dynamics == cfg.env.dynamics


def test_noncooperative_aircraft_are_left_out_of_the_learners_mask():
    cfg = tiny_config(dense_share=0.5, off_nominal=OFF_NOMINAL)
    sim = MixedSim(cfg)
    zero = np.zeros((cfg.num_envs, cfg.num_agents, 2))
    seen_noncoop = False
    for _ in range(12):
        sim.step(zero)
        start = 0
        for s, o in zip(sim.sims, sim.observations):
            part = sim.obs["active"][start : start + s.num_envs]
            start += s.num_envs
            if s.world:
                np.testing.assert_array_equal(part, o.active & ~s.noncoop)
                seen_noncoop |= bool((o.active & s.noncoop).any())
            else:
                np.testing.assert_array_equal(part, o.active)
    assert seen_noncoop


def test_a_run_with_off_nominal_episodes_trains_and_resumes_its_groups(tmp_path):
    cfg = tiny_config(off_nominal=OFF_NOMINAL)
    train(cfg, tmp_path)
    assert (tmp_path / "last.pt").exists()
    sim = MixedSim(cfg)
    again = MixedSim(cfg)
    again.load_state_dict(sim.state_dict())
    np.testing.assert_array_equal(again.obs["vector"], sim.obs["vector"])


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"share": 1.5}, "off_nominal.share"),
        ({"perception": {"dropout": 1.0}}, "off_nominal.perception.dropout"),
        ({"wind": {"from_deg_spread": 190.0}}, "off_nominal.wind.from_deg_spread"),
        ({"noncooperative": {"mode": "erratic"}}, "off_nominal.noncooperative.mode"),
    ],
)
def test_bad_off_nominal_training_names_the_field(data, match):
    with pytest.raises(ConfigError, match=match):
        tiny_config(off_nominal=data)


def test_bad_off_nominal_env_part_names_the_field_once():
    with pytest.raises(ConfigError, match=r"^env\.perception\.dropout"):
        tiny_config(env={"perception": {"dropout": 1.0}})


def test_filter_in_the_loop_executes_the_certified_command_and_prices_its_size():
    from layered_atm.stack import apply_filter
    from safety.cbf_filter import CBFConfig, CBFFilter, command_change

    kw = dict(dense_share=1.0, curriculum={"final": {"filter_correction": 2.0}})
    filtered = MixedSim(tiny_config(filter="cbf", **kw))
    plain = MixedSim(tiny_config(**kw))
    filt = CBFFilter(CBFConfig(dynamics=plain.dynamics))
    E, N = filtered.obs["active"].shape
    push = np.zeros((E, N, 2))
    push[..., 1] = plain.dynamics.a_max_mps2  # everyone accelerates into the queue ahead
    total = 0.0
    for _ in range(25):
        pre = plain.observations[0]
        certified, _ = apply_filter(filt, pre, push)
        d = certified - push
        size = np.where(pre.active, command_change(d[..., 0], d[..., 1], plain.dynamics), 0.0)
        r_plain, *_ = plain.step(certified)
        r_filt, _, _, _, sums = filtered.step(push)
        np.testing.assert_array_equal(filtered.sims[0].state, plain.sims[0].state)
        np.testing.assert_allclose(r_filt, r_plain - 2.0 * size, atol=1e-12)
        np.testing.assert_allclose(sums["filter_correction"], -2.0 * size.sum(), atol=1e-9)
        total += size.sum()
    assert total > 0.1  # the filter did correct


def test_the_filter_in_the_loop_flies_the_configured_evasion():
    from controllers.train_config import TrainConfig
    from safety.cbf_filter import EVASIONS

    field = next(f for f in dataclasses.fields(TrainConfig) if f.name == "filter_evasion")
    choices = tuple(field.metadata["choices"])
    assert choices == ("bearing", "predictive") and set(choices) <= set(EVASIONS)
    for evasion in choices:
        sim = MixedSim(tiny_config(filter="cbf", filter_evasion=evasion))
        assert sim.filter.config.evasion == evasion
    # the trigger the fine-tuning flew, whatever the filter's default
    assert sim.filter.config.evade_trigger == "condition"
    sim = MixedSim(tiny_config(filter="cbf", filter_evade_trigger="safe_set"))
    assert sim.filter.config.evade_trigger == "safe_set"


def test_without_the_filter_the_correction_term_is_zero():
    sim = MixedSim(tiny_config())
    *_, sums = sim.step(np.zeros(sim.obs["active"].shape + (2,)))
    assert sums["filter_correction"] == 0.0


def test_the_filter_in_the_loop_flies_the_configured_decay_rate():
    """``filter_gamma`` reaches the filter; left at None the nominal training world flies
    the profile's nominal default (1 under paper); the filter fine-tuning recipe pins the
    0.6 it was flown with."""
    import yaml

    assert MixedSim(tiny_config(filter="cbf")).filter.config.gamma == 1.0
    assert MixedSim(tiny_config(filter="cbf", filter_gamma=0.6)).filter.config.gamma == 0.6
    recipe = yaml.safe_load((ROOT / "configs" / "finetune_filter.yaml").read_text())
    assert TrainConfig.from_dict(recipe).filter_gamma == 0.6
