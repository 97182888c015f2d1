"""The centralized reference of the price-of-decentralization study."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.ablations.price_of_decentralization import (
    Traffic,
    route_points,
    solve_centralized,
    steady_rate,
)
from layered_atm.config import EnvConfig
from layered_atm.flow import FlowConfig, scheduled_releases
from layered_atm.network import load_network
from layered_atm.traffic import plan_episodes
from layered_atm.units import KT_TO_MPS
from layered_atm.validation import ConfigError


def test_the_reference_is_optimal_and_no_worse_than_the_scheduler():
    net = load_network("double_merge")
    cfg = EnvConfig(metering_interval_s=4.0)
    plan = plan_episodes(net, 12, [cfg], [5])
    traffic = Traffic(plan.spawn_time[0], plan.route_id[0], plan.entry_id[0], plan.v_max[0])
    res = solve_centralized(net, traffic, cfg, time_limit_s=30.0, mip_gap=1e-6)
    assert res["status"] == "optimal" and res["binaries"] > 0
    goal = np.array([route_points(net, cfg.approach_km)[r][-1][1] for r in traffic.route_id])
    free = traffic.demand_s + goal / traffic.v_max_mps
    assert (res["exit_s"] >= free - 1e-6).all()
    assert abs(res["objective_s"] - (res["exit_s"] - free).sum()) < 1e-6
    # the scheduler's plan, flown at its planned speed, is feasible for the reference
    release = scheduled_releases(
        net,
        plan.spawn_time,
        plan.route_id,
        plan.entry_id,
        plan.v_max,
        FlowConfig(mode="scheduled"),
        cfg.separation_km,
        cfg.spawn_speed_kt,
        cfg.approach_km,
    )[0]
    v_plan = np.minimum(FlowConfig().planned_speed_kt * KT_TO_MPS, plan.v_max[0])
    scheduled_delay = (release + goal / v_plan - free).sum()
    assert res["objective_s"] <= scheduled_delay + 1e-6


def test_steady_rate_is_the_middle_half_of_the_exits():
    exits = np.array([0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 1000.0])
    assert steady_rate(exits, 8) == 6.0  # exits 2..5: 3 in 30 s
    assert np.isnan(steady_rate(np.array([5.0]), 8))


def test_bad_adaptive_parameters_name_the_field():
    from experiments.ablations import flow_held_out, price_of_decentralization

    with pytest.raises(ConfigError, match="flow.merge_gap_km=-1.0 must be >= 0"):
        price_of_decentralization.run(["--agents", "4", "--merge-gap-km", "-1"])
    with pytest.raises(ConfigError, match="flow.merge_spacing_km=0.0 must be > 0"):
        flow_held_out.compare_flows(merges=1, adaptive={"merge_spacing_km": 0.0})


def test_the_filters_fallback_rules_reach_the_flown_stacks_and_bad_ones_are_named():
    from experiments.ablations import flow_held_out, price_of_decentralization

    with pytest.raises(ConfigError, match="--evasion bearing needs --filter cbf"):
        price_of_decentralization.run(["--agents", "4", "--filter", "none", "--evasion", "bearing"])
    with pytest.raises(SystemExit):  # argparse names the flag and its choices
        price_of_decentralization.build_parser().parse_args(["--evade-trigger", "never"])
    res = flow_held_out.compare_flows(
        merges=1, agents=2, rates=(6.0,), evasion="bearing", evade_trigger="condition"
    )
    assert (res["evasion"], res["evade_trigger"]) == ("bearing", "condition")
    assert res["filter_barrier"] == "turn_aware"  # the paper default
    straight = flow_held_out.compare_flows(
        merges=1, agents=2, rates=(6.0,), filter_barrier="closest_approach"
    )
    assert straight["filter_barrier"] == "closest_approach"
    assert "(closest_approach)" in flow_held_out.markdown(straight)
    # each controller's admission (the learned stack's, the flow layer's defaults)
    assert res["flow_parameters"] == {
        "rule": {"merge_gap_km": 0.3, "merge_spacing_km": 0.2, "merge_angle_free_deg": 180},
        "marl": {"merge_gap_km": 0.05, "merge_spacing_km": 0.1, "merge_angle_free_deg": 90},
    }
    md = flow_held_out.markdown(res)
    assert "marl merge_angle_free_deg 90, merge_gap_km 0.05, merge_spacing_km 0.1" in md
    with pytest.raises(ConfigError, match="evade_trigger"):
        flow_held_out.compare_flows(merges=1, agents=2, rates=(6.0,), evade_trigger="never")


def test_the_filter_barrier_reaches_the_flown_stacks(tmp_path, monkeypatch):
    """``--filter-barrier`` is the barrier of every flown row's filter and is recorded; it
    needs ``--filter cbf``."""
    import json

    from experiments.ablations import price_of_decentralization

    flown = []
    episode_exits = price_of_decentralization._episode_exits

    def recording(spec):  # noqa: ANN001, ANN202
        flown.append(spec.filter_barrier)
        return episode_exits(spec)

    monkeypatch.setattr(price_of_decentralization, "_episode_exits", recording)
    out = tmp_path / "price.json"
    argv = ["--scenarios", "merge", "--agents", "4", "--trials", "1", "--out", str(out)]
    price_of_decentralization.run([*argv, "--filter-barrier", "turn_aware"])
    assert flown == ["turn_aware"] * len(price_of_decentralization.FLOWN)
    assert json.loads(out.read_text())[0]["filter_barrier"] == "turn_aware"
    with pytest.raises(ConfigError, match="--filter-barrier route needs --filter cbf"):
        price_of_decentralization.run(
            ["--agents", "4", "--filter", "none", "--filter-barrier", "route"]
        )
