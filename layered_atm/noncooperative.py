"""Non-cooperative aircraft: ``count`` aircraft per episode that ignore the stack (the
policy and the safety filter) from ``start_s`` on, in one of three modes:

* ``route``: fly their route with the pursuit steering of the rule-based controller
  (:mod:`layered_atm.steering`) at full speed (acceleration at its limit);
* ``straight``: hold heading and speed (zero commands);
* ``frozen``: hold the last command the stack gave them before ``start_s`` (a stuck
  autopilot).

Their commands replace the stack's before the actuators (command delay, limits) act on
them. The other aircraft see them as any other traffic and are not told which they are,
unless ``declared``: then they are flagged in the perceived world
(:attr:`layered_atm.perception.SensedWorld.flagged`, e.g. a transponder status), and the
CBF filter of each other aircraft takes the whole of each pair's condition toward a
flagged neighbour (responsibility 1 instead of its share).
The separation record of :mod:`layered_atm.metrics` splits cooperative pairs from pairs
with a non-cooperative aircraft.

:func:`draw_roles` picks, per episode, which aircraft are non-cooperative and which are
faulty (:mod:`layered_atm.actuation`), at random from the episode's key and disjoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layered_atm.random_streams import CH_ROLE, uniform
from layered_atm.steering import pursuit_turn_rate
from layered_atm.validation import ConfigError, require_choice, require_positive

NONCOOP_MODES = ("route", "straight", "frozen")


@dataclass(frozen=True)
class NonCooperativeConfig:
    """``count`` non-cooperative aircraft per episode flying ``mode`` (one of
    :data:`NONCOOP_MODES`) from ``start_s`` (s) on, in a share ``episode_share`` of the
    episodes (drawn per episode from its key; 1: every episode), flagged to the others if
    ``declared`` (module docstring); none by default."""

    count: int = 0
    mode: str = "route"
    start_s: float = 0.0
    episode_share: float = 1.0
    declared: bool = False

    @property
    def enabled(self) -> bool:
        return self.count > 0

    def validate(self) -> None:
        p = "noncooperative."
        if isinstance(self.count, bool) or not isinstance(self.count, int) or self.count < 0:
            raise ConfigError(f"{p}count={self.count!r} must be an integer >= 0")
        require_choice(p + "mode", self.mode, NONCOOP_MODES)
        require_positive(p + "start_s", self.start_s, allow_zero=True)
        if not isinstance(self.declared, bool):
            raise ConfigError(f"{p}declared must be true or false")
        if not 0.0 <= self.episode_share <= 1.0:
            raise ConfigError(f"{p}episode_share={self.episode_share!r} must be in [0, 1]")


def draw_roles(
    key: np.ndarray, n: int, noncoop: int, faults: int, noncoop_share: float = 1.0
) -> tuple[np.ndarray, ...]:
    """``(noncooperative, faulty)`` masks ``(E, N)`` of the episodes keyed ``key (E,)``:
    the aircraft in a random order (per episode), the first ``noncoop`` non-cooperative
    (in a share ``noncoop_share`` of the episodes, drawn per episode; in the others
    none), the next ``faults`` faulty."""
    if noncoop + faults > n:
        raise ConfigError(
            f"noncooperative.count + actuation.faults = {noncoop + faults} exceeds the "
            f"number of aircraft ({n})"
        )
    rank = np.argsort(np.argsort(uniform(key[:, None], CH_ROLE, np.arange(n)[None, :]), -1), -1)
    with_noncoop = uniform(key, CH_ROLE, -1) < noncoop_share
    return (rank < noncoop) & with_noncoop[:, None], (rank >= noncoop) & (rank < noncoop + faults)


def override_commands(
    cfg: NonCooperativeConfig,
    command: np.ndarray,
    noncoop: np.ndarray,
    frozen: np.ndarray,
    t_s: np.ndarray,
    obs: object,
    limits: np.ndarray,
) -> np.ndarray:
    """The stack's ``command (E, N, 2)`` with the non-cooperative aircraft's replaced
    (module docstring), at episode time ``t_s (E,)``. ``frozen (E, N, 2)`` is updated in
    place with the commands given before ``start_s`` (mode ``frozen``); ``obs`` is the
    observation the commands were taken from (each aircraft's own state and corridor),
    ``limits (E, N, 3)`` the aircraft's actuator limits."""
    before = (t_s < cfg.start_s - 1e-9)[:, None]
    if cfg.mode == "frozen":
        frozen[:] = np.where((before & noncoop)[..., None], command, frozen)
    takeover = noncoop & ~before
    if not takeover.any():
        return command
    if cfg.mode == "straight":
        own = np.zeros_like(command)
    elif cfg.mode == "frozen":
        own = frozen
    else:
        omega = pursuit_turn_rate(
            obs.state,
            obs.corridor_entry,
            obs.corridor_axis,
            obs.corridor_length,
            obs.goal,
            limits[..., 0],
        )
        own = np.stack([omega, limits[..., 2]], axis=-1)
    return np.where(takeover[..., None], own, command)
