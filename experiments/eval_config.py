"""One description of an evaluation: :class:`EvalConfig`, and its command-line flags.

``layered-atm eval`` parses its flags into an :class:`EvalConfig`; ``reproduce`` and every
ablation build theirs from a base with :func:`dataclasses.replace`. The flags are
declared once here (:data:`FLAGS`, :func:`add_eval_arguments`): a command adds the ones
it takes, with its own defaults where they differ.

Validation: every field's type and bounds (:func:`layered_atm.validation.check_fields`)
and the cross-field rules of :meth:`EvalConfig.validate`; messages name the flag
(``--trials 0 must be >= 1``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from layered_atm.config import DYNAMICS_PROFILES, ROUTE_ASSIGNMENTS, SPAWN_MODES, TRAFFIC_MODES
from layered_atm.validation import ConfigError, check_fields, spec

FILTERS = ("cbf", "none")
CONTROLLERS = ("marl", "rule")
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class EvalConfig:
    """Everything that defines an evaluation run (``layered-atm eval``).

    ``agents``: aircraft counts; ``trials`` per count (None: the paper's, 50 for 10-30
    aircraft and 10 for 40 or more); ``heterogeneous``: slow aircraft per episode, an
    integer K or a fraction of N in (0, 1); ``episode_s`` (None: per scenario and count,
    :func:`experiments.evaluate.default_episode_s`); ``traffic_mode`` (flag ``--traffic``):
    per-trial randomness of the spawns (:class:`layered_atm.config.TrafficConfig`;
    ``stochastic`` by default, so that trials differ; ``deterministic`` is every trial's
    traffic exactly as the simulator's default); ``controller`` None: the learned
    policy when its checkpoint is installed, else the rule-based controller; ``policy``
    None: the shipped policy trained for ``dynamics``; ``workers`` None: all cores.
    """

    scenario: str
    out: str
    agents: tuple[int, ...] = (10, 20, 30, 40)
    trials: int | None = spec(None, ge=1)
    filter: str = spec("cbf", choices=FILTERS)
    filter_walls: bool = False
    controller: str | None = spec(None, choices=(None, *CONTROLLERS))
    policy: str | None = None
    heterogeneous: float = spec(0.0, ge=0)
    dynamics: str = spec("paper", choices=DYNAMICS_PROFILES)
    spawn: str = spec("metered", choices=SPAWN_MODES)
    traffic_mode: str = spec("stochastic", choices=TRAFFIC_MODES)
    route_assignment: str = spec("round_robin", choices=ROUTE_ASSIGNMENTS)
    episode_s: float | None = spec(None, gt=0)
    seed: int = spec(0, ge=0)
    workers: int | None = spec(None, ge=1)
    backend: str = spec("local", choices=BACKENDS)
    address: str | None = None
    nmac_km: float = spec(0.1, gt=0)
    save_episodes: int = spec(1, ge=0)
    progress: bool = True

    def validate(self) -> None:
        """Cross-field rules (each field's own type and bounds: :meth:`checked`)."""
        if not self.agents:
            raise ConfigError("--agents needs at least one aircraft count")
        for n in self.agents:
            if n < 1:
                raise ConfigError(f"--agents {n}: aircraft counts must be >= 1")
        if len(set(self.agents)) != len(self.agents):
            raise ConfigError(f"--agents {list(self.agents)}: repeated aircraft count")
        if self.heterogeneous >= 1 and not float(self.heterogeneous).is_integer():
            raise ConfigError(
                f"--heterogeneous {self.heterogeneous!r} must be an integer "
                "K >= 0 or a fraction 0 < x < 1"
            )
        if self.address and self.backend != "ray":
            raise ConfigError("--address is only used with --backend ray")
        if self.filter_walls and self.filter != "cbf":
            raise ConfigError(f"--filter-walls needs --filter cbf (got --filter {self.filter})")
        if self.controller == "rule" and self.policy is not None:
            raise ConfigError("--policy is only used with --controller marl")

    def checked(self) -> EvalConfig:
        """This config, every field and rule checked (ConfigError naming the flag)."""
        try:
            check_fields(self)
        except ConfigError as exc:
            raise ConfigError(_as_flag(str(exc))) from None
        self.validate()
        return self

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace, **fixed: Any) -> EvalConfig:  # noqa: ANN401
        """The config of parsed flags (those :func:`add_eval_arguments` declared; the
        others keep their defaults); ``fixed`` sets fields the command decides itself."""
        names = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in vars(ns).items() if k in names}
        values.update(fixed)
        if isinstance(values.get("heterogeneous"), str) or values.get("heterogeneous") is None:
            values["heterogeneous"] = parse_heterogeneous(values.get("heterogeneous"))
        if "agents" in values:
            values["agents"] = tuple(values["agents"])
        return cls(**values).checked()


def flag_of(name: str) -> str:
    """The command-line flag of the :class:`EvalConfig` field ``name``: ``--trials``,
    ``--episode-s``; ``--traffic`` for ``traffic_mode``."""
    return FLAGS.get(name, {}).get("flag", "--" + name.replace("_", "-"))


def _as_flag(message: str) -> str:
    """``trials=0 must be >= 1`` -> ``--trials 0 must be >= 1``."""
    for f in dataclasses.fields(EvalConfig):
        for sep in ("=", "["):
            if message.startswith(f.name + sep):
                rest = message[len(f.name) + 1 :] if sep == "=" else message[len(f.name) :]
                return f"{flag_of(f.name)} {rest}"
    return message


def parse_heterogeneous(value: str | float | None) -> float:
    """``K`` (int >= 0) or a fraction ``0 < x < 1``; returned as a float."""
    if value is None:
        return 0.0
    try:
        x = float(value)
    except ValueError:
        raise ConfigError(
            f"--heterogeneous {value!r} must be an integer K >= 0 or a fraction 0 < x < 1"
        ) from None
    if not math.isfinite(x) or x < 0 or (x >= 1 and not x.is_integer()):
        raise ConfigError(
            f"--heterogeneous {value!r} must be an integer K >= 0 or a fraction 0 < x < 1"
        )
    return x


# ---------------------------------------------------------------------------- flags
FLAGS: dict[str, dict[str, Any]] = {
    "scenario": {
        "help": "built-in network (single, merge, double_merge, split_merge, "
        "combined) or a network YAML file"
    },
    "agents": {"type": int, "nargs": "+", "metavar": "N", "help": "aircraft counts"},
    "trials": {
        "type": int,
        "help": "trials per aircraft count (default: the paper's, 50 for 10-30, 10 for 40 or more)",
    },
    "filter": {"choices": FILTERS, "help": "tactical safety layer"},
    "filter_walls": {
        "action": "store_true",
        "help": "with --filter cbf: add the corridor-wall barrier, which keeps "
        "aircraft inside their corridor where separation allows "
        "(safety.CBFConfig.corridor_walls)",
    },
    "controller": {
        "choices": CONTROLLERS,
        "help": "flow-shaping policy (default: marl once the shipped checkpoint "
        "controllers/checkpoints/default.pt exists, else rule)",
    },
    "policy": {
        "metavar": "PATH",
        "help": "learned policy: a shipped name (default, authors_code) or a "
        "checkpoint file (implies --controller marl; without it, the shipped "
        "policy trained for --dynamics)",
    },
    "heterogeneous": {
        "metavar": "K",
        "help": "K aircraft per episode limited to 140 kt, or a fraction (0.3 = round(0.3 N))",
    },
    "dynamics": {"choices": DYNAMICS_PROFILES, "help": "dynamics profile"},
    "spawn": {"choices": SPAWN_MODES, "help": "entry: metered at each entry point, or queued"},
    "traffic_mode": {
        "flag": "--traffic",
        "choices": TRAFFIC_MODES,
        "help": "per-trial randomness of the traffic: shuffled route and entry "
        "order, jittered release times, spawn points, headings "
        "(layered_atm.config.TrafficConfig); deterministic: every trial's "
        "traffic as the simulator's default",
    },
    "route_assignment": {"choices": ROUTE_ASSIGNMENTS, "help": "routes of the aircraft"},
    "episode_s": {
        "type": float,
        "metavar": "S",
        "help": "episode length in s (default: per scenario and count, see docs)",
    },
    "seed": {"type": int, "help": "base seed, an integer >= 0"},
    "workers": {
        "type": int,
        "metavar": "W",
        "help": "parallel worker processes (default: all cores)",
    },
    "backend": {"choices": BACKENDS, "help": "where trials run"},
    "address": {"help": "Ray cluster address (--backend ray)"},
    "nmac_km": {"type": float, "help": "NMAC distance for the NMAC count, km"},
    "save_episodes": {
        "type": int,
        "metavar": "K",
        "help": "keep per-step records of the first K trials per count",
    },
    "out": {"metavar": "DIR", "help": "output folder"},
}


def add_eval_arguments(
    parser: argparse.ArgumentParser,
    names: tuple[str, ...] | None = None,
    required: tuple[str, ...] = (),
    **defaults: Any,
) -> None:  # noqa: ANN401
    """Add the flags of the :class:`EvalConfig` fields ``names`` (all, in field order, if
    None) to ``parser``; ``required`` flags have no default; ``defaults`` override the
    config's. ``progress`` is the flag ``--no-progress``; a ``"flag"`` entry of
    :data:`FLAGS` names a flag other than the field's (:func:`flag_of`)."""
    fields = {f.name: f for f in dataclasses.fields(EvalConfig)}
    for name in names or tuple(fields):
        if name == "progress":
            parser.add_argument(
                "--no-progress", dest="progress", action="store_false", help="no progress bar"
            )
            continue
        kw = dict(FLAGS[name])
        flag = flag_of(name)
        kw.pop("flag", None)
        kw["dest"] = name
        if name in required:
            parser.add_argument(flag, required=True, **kw)
            continue
        f = fields[name]
        default = defaults.get(name, None if f.default is dataclasses.MISSING else f.default)
        if kw.get("nargs") == "+" and default is not None:
            default = list(default)
        if kw.get("action") == "store_true":
            parser.add_argument(flag, default=bool(default), **kw)
            continue
        if default is not None and "help" in kw:
            shown = " ".join(map(str, default)) if isinstance(default, list) else default
            kw["help"] += f" (default: {shown})"
        parser.add_argument(flag, default=default, **kw)
