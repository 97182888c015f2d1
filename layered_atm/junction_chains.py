"""Randomly drawn junction chains: held-out corridor networks for zero-shot validation.

A chain is ``legs`` corridors flown one after the other. Corridor ``i`` has heading
``h_i``, length ``L_i`` and the chain's width ``w``; the junction after it turns by
``tau_i`` and its gap (exit gate to next entry gate) of length ``g_i`` bisects the turn,
as at the paper's junctions::

    exit_i      = entry_i + L_i (cos h_i, sin h_i)
    entry_{i+1} = exit_i + g_i (cos(h_i + tau_i / 2), sin(h_i + tau_i / 2))
    h_{i+1}     = h_i + tau_i

with ``L_i`` in ``length_km``, ``g_i`` in ``gap_km``, ``|tau_i|`` in ``turn_deg`` (random
sign), ``w`` in ``width_km`` and ``h_0`` uniform. One route flies the whole chain.

The policy is trained on the single corridor only; these networks are *not* the
paper's evaluation networks, so selecting a checkpoint by its score on them is not
tuning on the evaluation networks (:func:`controllers.mappo.validate_transfer`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from layered_atm.network import Corridor, Network
from layered_atm.validation import ConfigError, require_positive


@dataclass(frozen=True)
class JunctionChainRanges:
    """Ranges the chains are drawn from (km, degrees)."""

    legs: int = 4
    length_km: tuple[float, float] = (1.2, 2.0)
    gap_km: tuple[float, float] = (0.1, 0.5)
    turn_deg: tuple[float, float] = (0.0, 90.0)
    width_km: tuple[float, float] = (0.2, 0.3)

    def validate(self) -> None:
        if not isinstance(self.legs, int) or self.legs < 2:
            raise ConfigError(f"junction_chains.legs={self.legs!r} must be an integer >= 2")
        for name in ("length_km", "gap_km", "turn_deg", "width_km"):
            lo, hi = getattr(self, name)
            if name == "turn_deg":
                if not 0.0 <= lo <= hi <= 180.0:
                    raise ConfigError(f"junction_chains.turn_deg={[lo, hi]} must satisfy "
                                      "0 <= low <= high <= 180")
                continue
            require_positive(f"junction_chains.{name}[0]", lo)
            if hi < lo:
                raise ConfigError(f"junction_chains.{name}={[lo, hi]}: high must be >= low")


def junction_chain(rng: np.random.Generator, ranges: JunctionChainRanges | None = None,
                   name: str = "junction_chain") -> Network:
    """One chain drawn with ``rng`` (see the module docstring)."""
    r = ranges or JunctionChainRanges()
    r.validate()
    width = float(rng.uniform(*r.width_km))
    heading = float(rng.uniform(-math.pi, math.pi))
    entry = (0.0, 0.0)
    corridors = []
    for i in range(r.legs):
        length = float(rng.uniform(*r.length_km))
        exit_ = (entry[0] + length * math.cos(heading), entry[1] + length * math.sin(heading))
        corridors.append(Corridor(f"J{i}", entry, exit_, width))
        turn = math.radians(float(rng.uniform(*r.turn_deg))) * float(rng.choice([-1.0, 1.0]))
        gap = float(rng.uniform(*r.gap_km))
        mid = heading + 0.5 * turn
        entry = (exit_[0] + gap * math.cos(mid), exit_[1] + gap * math.sin(mid))
        heading += turn
    return Network(name, tuple(corridors), (tuple(c.id for c in corridors),))


def junction_chains(count: int, seed: int,
                    ranges: JunctionChainRanges | None = None) -> list[Network]:
    """``count`` chains, the same for the same ``seed``."""
    if not isinstance(count, int) or count < 1:
        raise ConfigError(f"count={count!r} must be an integer >= 1")
    rng = np.random.default_rng(seed)
    return [junction_chain(rng, ranges, name=f"junction_chain_{seed}_{k}") for k in range(count)]
