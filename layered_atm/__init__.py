"""layered-atm: decentralized air-traffic management of AAM corridor networks.

Layers: a batched corridor-network simulator (:mod:`layered_atm.sim`), a flow-shaping
policy (:mod:`controllers`, e.g. ``controllers.load_policy("default")``), a tactical
CBF-QP safety filter (:mod:`safety`), composed by :class:`layered_atm.Stack`; the
experiment harness lives in :mod:`experiments`. This package depends on none of them:
they build on its interfaces (:mod:`layered_atm.stack`).
"""

from layered_atm.config import DynamicsConfig, EnvConfig, SingleCorridorRandomization
from layered_atm.env import CorridorEnv
from layered_atm.network import Corridor, Network, load_network
from layered_atm.observations import NEIGHBOR_DIM, OBS_DIM, Observation
from layered_atm.sim import BatchedCorridorSim, StepResult
from layered_atm.stack import Stack
from layered_atm.validation import ConfigError

__all__ = [
    "CorridorEnv",
    "BatchedCorridorSim",
    "ConfigError",
    "Corridor",
    "DynamicsConfig",
    "EnvConfig",
    "NEIGHBOR_DIM",
    "Network",
    "OBS_DIM",
    "Observation",
    "SingleCorridorRandomization",
    "Stack",
    "StepResult",
    "load_network",
]
__version__ = "0.1.0"
