"""Controllers of the flow-shaping layer: the learned policy (:func:`load_policy`,
:class:`MARLPolicy`) and the rule-based baseline (:class:`RuleBasedController`).

Executing a policy imports only :mod:`controllers.policy`, :mod:`controllers.model` and
:mod:`controllers.checkpoint`; training lives in :mod:`controllers.train` and the modules
it imports (``train_config``, ``training_env``, ``behaviour_cloning``, ``held_out``,
``train_state``), loaded only when used.
"""

from controllers.policy import MARLPolicy, load_policy
from controllers.rule_based import RuleBasedController

__all__ = ["MARLPolicy", "RuleBasedController", "load_policy"]
