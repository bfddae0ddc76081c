"""nsac_jax: Neural+Symbolic Actor-Critic with rule-ensemble actors, in JAX."""

from nsac_jax.rules import RuleEnsemble, empty_ensemble
from nsac_jax.supervised import RuleModel, fit_rule_ensemble, make_fit

__version__ = "0.1.0"

__all__ = ["RuleEnsemble", "RuleModel", "empty_ensemble", "fit_rule_ensemble", "make_fit", "__version__"]
