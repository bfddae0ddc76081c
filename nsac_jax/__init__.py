"""nsac_jax: Neural+Symbolic Actor-Critic with rule-ensemble actors, in JAX."""

__version__ = "0.1.0"

import os as _os

if _os.environ.get("NSAC_COORDINATOR"):  # multi-host: before gymnax's import starts the XLA backend
    from nsac_jax.sharding import initialize_distributed as _initialize_distributed

    _initialize_distributed()

from nsac_jax.config import NSACConfig
from nsac_jax.policy import PolicyFormatError, RulePolicy
from nsac_jax.rules import RuleEnsemble, empty_ensemble
from nsac_jax.supervised import RuleModel, fit_rule_ensemble, make_fit
from nsac_jax.train import TrainResult, make_train

__all__ = [
    "NSACConfig", "PolicyFormatError", "RuleEnsemble", "RuleModel", "RulePolicy", "TrainResult",
    "empty_ensemble", "fit_rule_ensemble", "make_fit", "make_train", "__version__",
]
