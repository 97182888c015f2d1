"""Wind: a uniform field with gusts, entering the dynamics as ground velocity = air
velocity + wind.

The wind over an episode's whole airspace at step ``k`` is ``w_k = w_mean + g_k`` (m/s,
world frame, x east and y north). ``w_mean`` has speed ``speed_kt`` and blows *from* the
bearing ``from_deg`` (degrees clockwise from north, as a weather report gives it):
``w_mean = -|w| (sin from, cos from)``; ``from_deg = 270`` is a west wind, blowing toward
+x. The gust ``g`` is a two-dimensional Ornstein-Uhlenbeck process with standard
deviation ``gust_kt`` per axis and time constant ``gust_time_constant_s = tau``, sampled
exactly at the steps:

    g_0 ~ N(0, sigma^2 I),   g_{k+1} = a g_k + sigma sqrt(1 - a^2) n_k,   a = exp(-dt / tau)

(``n_k`` standard normal, counter-based per episode: :mod:`layered_atm.random_streams`),
so ``g`` is stationary with correlation ``exp(-|t - t'| / tau)``. During a step the wind
is held at ``w_k``: each aircraft moves on the straight segment ``p_{k+1} = p_k + dt (v_k
(cos theta_k, sin theta_k) + w_k)``, so the exact between-step separation check stays
exact.

Per-episode variation (for training and Monte-Carlo studies): with
``speed_spread_kt = s`` the episode's mean speed is drawn uniformly from ``[speed_kt - s,
speed_kt + s]``, and with ``from_deg_spread = d`` its bearing uniformly from ``[from_deg -
d, from_deg + d]`` (``d = 180``: any direction), both from the episode's key
(:func:`episode_mean_wind`). With both spreads 0 every episode has the same mean wind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from layered_atm.random_streams import CH_GUST, CH_WIND, normal, uniform
from layered_atm.units import KT_TO_MPS
from layered_atm.validation import ConfigError, require_finite, require_positive


@dataclass(frozen=True)
class WindConfig:
    """Mean wind ``speed_kt`` (kt) from ``from_deg`` (deg clockwise from north), gusts of
    ``gust_kt`` (kt, standard deviation per axis) with time constant
    ``gust_time_constant_s`` (s); per-episode spreads ``speed_spread_kt`` (kt) and
    ``from_deg_spread`` (deg, at most 180) of the mean (module docstring). Calm (0 kt, no
    gusts) by default."""

    speed_kt: float = 0.0
    from_deg: float = 270.0
    gust_kt: float = 0.0
    gust_time_constant_s: float = 10.0
    speed_spread_kt: float = 0.0
    from_deg_spread: float = 0.0

    @property
    def enabled(self) -> bool:
        return self.speed_kt > 0 or self.gust_kt > 0

    def validate(self) -> None:
        require_positive("wind.speed_kt", self.speed_kt, allow_zero=True)
        require_finite("wind.from_deg", self.from_deg)
        require_positive("wind.gust_kt", self.gust_kt, allow_zero=True)
        require_positive("wind.gust_time_constant_s", self.gust_time_constant_s)
        require_positive("wind.speed_spread_kt", self.speed_spread_kt, allow_zero=True)
        if self.speed_spread_kt > self.speed_kt:
            raise ConfigError(
                f"wind.speed_spread_kt={self.speed_spread_kt!r} must be <= wind.speed_kt="
                f"{self.speed_kt!r} (the drawn speed would be negative)"
            )
        require_positive("wind.from_deg_spread", self.from_deg_spread, allow_zero=True)
        if self.from_deg_spread > 180.0:
            raise ConfigError(
                f"wind.from_deg_spread={self.from_deg_spread!r} must be in [0, 180] deg"
            )

    def mean_mps(self) -> np.ndarray:
        """The mean wind vector (m/s, world frame)."""
        b = math.radians(self.from_deg)
        return -self.speed_kt * KT_TO_MPS * np.array([math.sin(b), math.cos(b)])


def episode_mean_wind(cfg: WindConfig, key: np.ndarray) -> np.ndarray:
    """The mean wind ``(E, 2)`` (m/s, world frame) of the episodes keyed ``key (E,)``:
    :meth:`WindConfig.mean_mps` for every episode when both spreads are 0, else drawn
    (module docstring)."""
    if cfg.speed_spread_kt == 0 and cfg.from_deg_spread == 0:
        return np.broadcast_to(cfg.mean_mps(), (len(key), 2)).copy()
    u = uniform(key[:, None], CH_WIND, np.arange(2)[None, :])
    speed = (cfg.speed_kt + cfg.speed_spread_kt * (2.0 * u[:, 0] - 1.0)) * KT_TO_MPS
    b = np.radians(cfg.from_deg + cfg.from_deg_spread * (2.0 * u[:, 1] - 1.0))
    return -speed[:, None] * np.stack([np.sin(b), np.cos(b)], axis=-1)


def initial_gust(cfg: WindConfig, key: np.ndarray) -> np.ndarray:
    """``g_0 (E, 2)`` (m/s) of the episodes keyed ``key (E,)``."""
    sigma = cfg.gust_kt * KT_TO_MPS
    return sigma * normal(key[:, None], CH_GUST, -1, np.arange(2)[None, :])


def next_gust(
    cfg: WindConfig, g: np.ndarray, key: np.ndarray, step: np.ndarray, dt_s: float
) -> np.ndarray:
    """``g_{k+1} (E, 2)`` from ``g_k`` at step ``k = step (E,)``."""
    if cfg.gust_kt == 0:
        return g
    sigma = cfg.gust_kt * KT_TO_MPS
    a = math.exp(-dt_s / cfg.gust_time_constant_s)
    n = normal(key[:, None], CH_GUST, step[:, None], np.arange(2)[None, :])
    return a * g + sigma * math.sqrt(1.0 - a * a) * n
