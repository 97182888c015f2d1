"""Counter-based random numbers for the off-nominal world.

Every random quantity of the off-nominal world (sensor noise, dropouts, gusts, which
aircraft are faulty) is a pure function of an episode's 64-bit ``key`` and integer
counters (the step, the aircraft, the neighbour, a channel): ``uniform(key, c1, c2, ...)``
hashes them with the SplitMix64 finalizer,

    h_0 = key,   h_{k+1} = mix(h_k XOR (c_k + 0x9E3779B97F4A7C15)),
    mix(z): z ^= z >> 30; z *= 0xBF58476D1CE4E5B9; z ^= z >> 27; z *= 0x94D049BB133111EB;
            z ^= z >> 31            (arithmetic modulo 2^64)

and returns the top 53 bits of ``h`` as a float in [0, 1). Gaussian numbers come from two
such uniforms by the Box-Muller transform. Nothing is drawn from a generator, so an
episode's noise does not depend on which episodes share its batch, on the order of the
calls, or on what else was drawn, and there is no generator state to save: a resumed
simulator continues with the same noise. :func:`pair_uniform` is the same hash compiled
for the kernels (a test checks it against :func:`uniform`).

Channels (the first counter) keep the streams of different quantities apart.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from layered_atm import kernel_cache

kernel_cache.configure()

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 2.0**-53

# channels
CH_ROLE = 1  # which aircraft are non-cooperative / faulty
CH_NOISE = 2  # sensed state of the others (position, velocity)
CH_BIAS = 3  # per-aircraft sensing bias
CH_NAV = 4  # own navigation error
CH_DROPOUT = 5  # per-pair dropout (compiled: pair_uniform)
CH_GUST = 6  # gust process
CH_WIND = 7  # per-episode mean wind (speed, bearing)


def _mix(z: np.ndarray) -> np.ndarray:
    z = z ^ (z >> np.uint64(30))
    z = z * _M1
    z = z ^ (z >> np.uint64(27))
    z = z * _M2
    return z ^ (z >> np.uint64(31))


def uniform(key: np.ndarray, *counters: np.ndarray | int) -> np.ndarray:
    """Uniform numbers in [0, 1), one per element of the broadcast of ``key`` (uint64)
    and the integer ``counters`` (module docstring)."""
    with np.errstate(over="ignore"):
        h = np.asarray(key, dtype=np.uint64)
        for c in counters:
            h = _mix(h ^ (np.asarray(c).astype(np.int64).astype(np.uint64) + GOLDEN))
    return (h >> np.uint64(11)).astype(np.float64) * _TO_UNIT


def normal(key: np.ndarray, *counters: np.ndarray | int) -> np.ndarray:
    """Standard normal numbers (Box-Muller on two :func:`uniform` streams)."""
    u1 = uniform(key, *counters, 0)
    u2 = uniform(key, *counters, 1)
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)


@njit(cache=True)
def _mix_scalar(z):  # pragma: no cover - compiled
    z = z ^ (z >> np.uint64(30))
    z = z * np.uint64(0xBF58476D1CE4E5B9)
    z = z ^ (z >> np.uint64(27))
    z = z * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def pair_uniform(key, step, i, j):  # pragma: no cover - compiled
    """``uniform(key, CH_DROPOUT, step, i, j)`` for one pair, compiled."""
    g = np.uint64(0x9E3779B97F4A7C15)
    h = np.uint64(key)
    h = _mix_scalar(h ^ (np.uint64(CH_DROPOUT) + g))
    h = _mix_scalar(h ^ (np.uint64(step) + g))
    h = _mix_scalar(h ^ (np.uint64(i) + g))
    h = _mix_scalar(h ^ (np.uint64(j) + g))
    return float(h >> np.uint64(11)) * 2.0**-53
