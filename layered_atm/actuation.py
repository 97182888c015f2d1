"""Actuation: command latency and degraded (faulty) aircraft.

**Command delay.** A command issued at step ``k`` acts at step ``k + d``, ``d =
command_delay_s / dt`` (a pipeline of ``d`` commands per aircraft, holding zero commands,
i.e. hold heading and speed, at the start of an episode and behind a newly entered
aircraft). Non-cooperative aircraft's commands pass through the same pipeline.

**Latency compensation** (``delay_compensation``, on by default): each aircraft knows the
commands it has issued that have not acted yet, so its flight management reports its
state ``d`` steps ahead, when the command it issues now will act: its own state (its
navigation position, its heading and airspeed) flown through the pending commands with
its limits and the current wind, and each sensed neighbour moved ahead ``d dt`` at its
sensed ground velocity and through the intent it broadcasts (below). The observation,
hence the policy and the filter, are built from that predicted world (a Smith
predictor), on the leg of its route the aircraft will be on by then: one predicted past
its corridor's exit line is observed on its next corridor (the truth changes leg up to
``d`` steps later). Metrics and the separation record stay the truth. Off, the layers above act
on the present state and their commands land ``d`` steps late.

**Intent broadcast** (``broadcast_intent``, on by default; it acts with the latency
compensation): with its state, each cooperative aircraft broadcasts what its pending
commands will do, as the deviation from straight flight they make over the delay::

    delta_j = g_j(k + d) - x_j(k) - d dt (v_j cos theta_j, v_j sin theta_j, 0, 0)

(``x_j(k)`` its ground state now, ``g_j(k + d)`` that state flown through the ``d``
pending commands with its limits and the current wind: position m, ground track rad, the
track's change wrapped to [-pi, pi), ground speed m/s). A receiver moves a neighbour it
received ``d dt`` ahead at its sensed ground velocity and adds the ``delta`` sent with
that reception (with a sensing delay, the one sent then). So the neighbours' states at
``k + d`` are as well known as their sensed states now, and the only unknown commands
are the ones issued now, as without a delay: the evaluation harness then declares no
lead time for the command delay to the CBF filter
(``experiments.trials.declared_lead_time_s``). Non-cooperative aircraft broadcast none
(predicted in straight flight), nor does a neighbour not received this step. Off, every
neighbour is predicted in straight flight over the delay.

**Faulty aircraft.** ``faults`` aircraft per episode (chosen at random, see
:func:`layered_atm.noncooperative.draw_roles`) fly with degraded actuators: turn rate
``|omega| <= fault_turn_rate_fraction omega_max``, acceleration ``a <=
fault_accel_fraction a_max``, braking ``a >= fault_brake_fraction a_min``, speed ``v <=
min(v_max_i, fault_v_max_kt)``. They cooperate (fly the stack's commands, clipped to
their limits). With ``fault_declared`` the limits are known to the layers above: the
observation's ``v_max_mps`` and :attr:`layered_atm.perception.SensedWorld.limits` carry
them; without, those layers see the nominal limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layered_atm.validation import (
    ConfigError,
    require_positive,
    require_range,
    require_whole_steps,
)


@dataclass(frozen=True)
class ActuationConfig:
    """Command latency ``command_delay_s`` (s, a whole number of steps) with or without
    ``delay_compensation`` and ``broadcast_intent``, and ``faults`` degraded aircraft per
    episode (module docstring); nominal by default."""

    command_delay_s: float = 0.0
    faults: int = 0
    fault_turn_rate_fraction: float = 0.5
    fault_accel_fraction: float = 0.5
    fault_brake_fraction: float = 0.5
    fault_v_max_kt: float = 120.0
    fault_declared: bool = True
    delay_compensation: bool = True
    broadcast_intent: bool = True

    @property
    def enabled(self) -> bool:
        return self.command_delay_s > 0 or self.faults > 0

    def delay_steps(self, dt_s: float) -> int:
        return int(round(self.command_delay_s / dt_s))

    @property
    def intent_shared(self) -> bool:
        """Whether the neighbours' intents enter the latency compensation: a command delay,
        compensated, with ``broadcast_intent``."""
        return self.command_delay_s > 0 and self.delay_compensation and self.broadcast_intent

    def validate(self, dt_s: float = 1.0) -> None:
        p = "actuation."
        require_positive(p + "command_delay_s", self.command_delay_s, allow_zero=True)
        require_whole_steps(p + "command_delay_s", self.command_delay_s, dt_s)
        if isinstance(self.faults, bool) or not isinstance(self.faults, int) or self.faults < 0:
            raise ConfigError(f"{p}faults={self.faults!r} must be an integer >= 0")
        for name in ("fault_turn_rate_fraction", "fault_accel_fraction", "fault_brake_fraction"):
            require_range(p + name, getattr(self, name), 0.0, 1.0)
            if getattr(self, name) <= 0:
                raise ConfigError(f"{p}{name} must be > 0 (a fraction of the nominal limit)")
        require_positive(p + "fault_v_max_kt", self.fault_v_max_kt)
        for name in ("fault_declared", "delay_compensation", "broadcast_intent"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{p}{name} must be true or false")


def aircraft_limits(
    omega_max: float, a_min: float, a_max: float, faulty: np.ndarray, cfg: ActuationConfig
) -> np.ndarray:
    """Per-aircraft limits ``(E, N, 3)``: omega_max (rad/s), a_min, a_max (m/s^2), the
    nominal ones degraded where ``faulty (E, N)``."""
    lim = np.empty(faulty.shape + (3,))
    lim[..., 0] = np.where(faulty, cfg.fault_turn_rate_fraction * omega_max, omega_max)
    lim[..., 1] = np.where(faulty, cfg.fault_brake_fraction * a_min, a_min)
    lim[..., 2] = np.where(faulty, cfg.fault_accel_fraction * a_max, a_max)
    return lim


def push_command(pipeline: np.ndarray, command: np.ndarray, running: np.ndarray) -> np.ndarray:
    """Shift the pipeline ``(E, d, N, 2)`` of the ``running (E,)`` episodes by one step,
    append ``command (E, N, 2)``, and return the commands that act now (the oldest)."""
    out = np.where(running[:, None, None], pipeline[:, 0], command)
    rolled = np.concatenate([pipeline[:, 1:], command[:, None]], axis=1)
    pipeline[running] = rolled[running]
    return out
