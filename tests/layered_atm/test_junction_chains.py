import math

import numpy as np
import pytest

from layered_atm.junction_chains import (
    JunctionChainRanges,
    JunctionMergeRanges,
    junction_chain,
    junction_chains,
    junction_merge,
    junction_merges,
)
from layered_atm.validation import ConfigError


def test_chain_geometry_follows_the_ranges_and_each_gap_bisects_its_turn():
    r = JunctionChainRanges(legs=5, turn_deg=(30.0, 80.0))
    net = junction_chain(np.random.default_rng(3), r)
    cs = net.corridors
    assert len(cs) == 5 and net.routes == (tuple(c.id for c in cs),)
    assert len({c.width_km for c in cs}) == 1 and 0.2 <= cs[0].width_km <= 0.3
    for a, b in zip(cs, cs[1:]):
        assert 1.2 <= a.length_km <= 2.0
        gap = (b.entry_km[0] - a.exit_km[0], b.entry_km[1] - a.exit_km[1])
        assert 0.1 <= math.hypot(*gap) <= 0.5
        turn = math.remainder(b.heading_rad - a.heading_rad, 2 * math.pi)
        assert math.radians(30.0) - 1e-9 <= abs(turn) <= math.radians(80.0) + 1e-9
        bisector = a.heading_rad + 0.5 * turn
        assert math.isclose(
            math.remainder(math.atan2(gap[1], gap[0]) - bisector, 2 * math.pi), 0.0, abs_tol=1e-9
        )


def test_chains_are_the_same_for_the_same_seed():
    a, b, c = junction_chains(3, 7), junction_chains(3, 7), junction_chains(3, 8)
    assert [n.corridors for n in a] == [n.corridors for n in b]
    assert [n.corridors for n in a] != [n.corridors for n in c]


def test_bad_ranges_name_the_field():
    with pytest.raises(ConfigError, match="junction_chains.legs"):
        JunctionChainRanges(legs=1).validate()
    with pytest.raises(ConfigError, match="junction_chains.turn_deg"):
        JunctionChainRanges(turn_deg=(10.0, 200.0)).validate()
    with pytest.raises(ConfigError, match="junction_chains.gap_km"):
        JunctionChainRanges(gap_km=(0.5, 0.1)).validate()
    with pytest.raises(ConfigError, match="count"):
        junction_chains(0, 1)


def _turn(a, b) -> float:
    return math.remainder(b.heading_rad - a.heading_rad, 2 * math.pi)


def _gap_bisects_turn(a, b) -> bool:
    gap = (b.entry_km[0] - a.exit_km[0], b.entry_km[1] - a.exit_km[1])
    off = math.remainder(
        math.atan2(gap[1], gap[0]) - a.heading_rad - 0.5 * _turn(a, b), 2 * math.pi
    )
    return math.isclose(off, 0.0, abs_tol=1e-9) and 0.1 - 1e-9 <= math.hypot(*gap) <= 0.5 + 1e-9


@pytest.mark.parametrize("streams", [2, 3])
def test_merge_streams_converge_on_the_trunk_from_both_sides(streams):
    r = JunctionMergeRanges(streams=(streams, streams), approach_deg=(30.0, 70.0))
    for seed in range(20):
        net = junction_merge(np.random.default_rng(seed), r)
        by_id = {c.id: c for c in net.corridors}
        trunk = [by_id[f"T{i}"] for i in range(r.trunk_legs)]
        assert len(net.routes) == streams == len(net.entry_corridors)
        assert len({c.width_km for c in net.corridors}) == 1
        for k, route in enumerate(net.routes):
            join = 1 if k == 2 else 0
            assert route == (f"S{k}",) + tuple(c.id for c in trunk[join:])
            legs = [by_id[i] for i in route]
            assert all(_gap_bisects_turn(a, b) for a, b in zip(legs, legs[1:]))
            assert 30.0 - 1e-9 <= math.degrees(abs(_turn(legs[0], legs[1]))) <= 70.0 + 1e-9
        # the first two streams arrive from opposite sides; the third from the side
        # opposite to the trunk leg it merges with
        assert _turn(by_id["S0"], trunk[0]) * _turn(by_id["S1"], trunk[0]) < 0
        if streams == 3:
            assert _turn(by_id["S2"], trunk[1]) * _turn(trunk[0], trunk[1]) <= 0


def test_merges_are_the_same_for_the_same_seed_and_fly_in_the_simulator():
    from layered_atm import BatchedCorridorSim, EnvConfig

    a, b, c = junction_merges(3, 7), junction_merges(3, 7), junction_merges(3, 8)
    assert [n.corridors for n in a] == [n.corridors for n in b]
    assert [n.corridors for n in a] != [n.corridors for n in c]
    sim = BatchedCorridorSim(a[0], 6, 1, config=EnvConfig(), seed=0)
    sim.reset(0)
    # round-robin routes: every stream's entry corridor gets aircraft
    assert set(sim.route_id[0].tolist()) == set(range(len(a[0].routes)))


def test_bad_merge_ranges_name_the_field():
    with pytest.raises(ConfigError, match="junction_merges.streams"):
        JunctionMergeRanges(streams=(2, 4)).validate()
    with pytest.raises(ConfigError, match="junction_merges.trunk_legs"):
        JunctionMergeRanges(trunk_legs=1).validate()
    with pytest.raises(ConfigError, match="junction_merges.approach_deg"):
        JunctionMergeRanges(approach_deg=(0.0, 40.0)).validate()
    with pytest.raises(ConfigError, match=r"junction_merges\.gap_km"):
        JunctionMergeRanges(gap_km=(0.5, 0.1)).validate()
    with pytest.raises(ConfigError, match=r"junction_merges\.turn_deg"):
        JunctionMergeRanges(turn_deg=(0.0, 200.0)).validate()
    with pytest.raises(ConfigError, match="count"):
        junction_merges(0, 1)
