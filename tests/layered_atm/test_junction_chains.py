import math

import numpy as np
import pytest

from layered_atm.junction_chains import JunctionChainRanges, junction_chain, junction_chains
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
        assert math.isclose(math.remainder(math.atan2(gap[1], gap[0]) - bisector, 2 * math.pi),
                            0.0, abs_tol=1e-9)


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
