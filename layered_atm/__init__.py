"""layered-atm: decentralized air-traffic management of AAM corridor networks.

Layers: a batched corridor-network simulator (:mod:`layered_atm.sim`), a flow-shaping
policy (:mod:`controllers`), a tactical CBF-QP safety filter (:mod:`safety`), composed
by :class:`layered_atm.Stack`; the experiment harness lives in :mod:`experiments`.
"""

from layered_atm.config import DynamicsConfig, EnvConfig, SingleCorridorRandomization
from layered_atm.network import Corridor, Network, load_network
from layered_atm.observations import NEIGHBOR_DIM, OBS_DIM, Observation
from layered_atm.sim import BatchedCorridorSim, StepResult
from layered_atm.stack import Stack
from layered_atm.validation import ConfigError


def load_policy(name_or_path: str = "default"):  # noqa: ANN201 - returns controllers.policy.MARLPolicy
    """Load the shipped learned policy (``"default"``) or any checkpoint file by path."""
    from controllers.policy import load_policy as _load

    return _load(name_or_path)


def __getattr__(name: str):  # noqa: ANN202 - module attribute
    """``CorridorEnv`` (the PettingZoo environment) is imported on first use: it pulls in
    pettingzoo and gymnasium, which the batched simulator does not need."""
    if name == "CorridorEnv":
        from layered_atm.env import CorridorEnv

        return CorridorEnv
    raise AttributeError(f"module 'layered_atm' has no attribute {name!r}")


__all__ = [
    "load_policy",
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
