"""``RulePolicy``: one trained rule policy with names, exact explanations and the
``nsac-policy/1`` file format.

logit of action a = sum of the weights of its rules whose conditions all hold (a rule with no
conditions always holds; conditions compare the state cast to float32 with float32 thresholds);
the greedy action is the arg-max logit (lowest index on ties); the stochastic policy is the softmax.
Single states are evaluated in plain numpy; batches by the jitted tensor code in ``rules``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from nsac_jax import rules as rules_lib
from nsac_jax.files import write_text_atomic
from nsac_jax.rule_text import Condition, Rule, ensemble_rules, format_number

FORMAT = "nsac-policy/1"


class PolicyFormatError(ValueError):
    """A policy file or mapping that is not a valid ``nsac-policy/1`` policy."""


def _producer() -> str:
    from nsac_jax import __version__

    return f"nsac_jax {__version__}"


class RulePolicy:
    """A rule policy over named features and actions.

    ``actions[a]`` is the list of ``Rule``s of action ``a`` (exactly as stored); ``ensemble`` holds
    the same rules as padded tensors ([A, K, C]) for batched, jitted evaluation.
    """

    def __init__(self, env: str, feature_names: Sequence[str], action_names: Sequence[str], actions: Sequence[Sequence[Rule]]):
        self.env = env
        self.feature_names = tuple(feature_names)
        self.action_names = tuple(action_names)
        self.actions = [list(a) for a in actions]
        self.ensemble = _to_ensemble(self.actions)

    # ----- construction -------------------------------------------------------------------
    @classmethod
    def from_ensemble(cls, ensemble: rules_lib.RuleEnsemble, spec) -> RulePolicy:
        """From padded tensors ([A, K, C], one seed) and an ``envs.EnvSpec``."""
        ensemble = jax.device_get(ensemble)
        actions = [ensemble_rules(ensemble, a) for a in range(ensemble.num_actions)]
        return cls(spec.id, spec.feature_names, spec.action_names, actions)

    @classmethod
    def from_result(cls, result, seed_index: int = 0, spec=None) -> RulePolicy:
        """From a (vmapped) ``TrainResult``: seed ``seed_index``'s ensemble. ``spec`` names features."""
        ensemble = result.ensemble
        if ensemble.features.ndim == 4:
            ensemble = jax.tree.map(lambda leaf: leaf[seed_index], ensemble)
        if spec is None:
            raise ValueError("spec: an envs.EnvSpec is needed for feature and action names")
        return cls.from_ensemble(ensemble, spec)

    # ----- evaluation -----------------------------------------------------------------------
    def _states(self, obs) -> tuple[np.ndarray, bool]:
        x = np.asarray(obs, dtype=np.float64)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != len(self.feature_names):
            raise ValueError(
                f"obs: expected {len(self.feature_names)} features ({', '.join(self.feature_names)}), got shape {np.shape(obs)}"
            )
        if not np.all(np.isfinite(x)):
            raise ValueError("obs: must contain only finite numbers")
        return x.astype(np.float32), single

    def logits(self, obs) -> np.ndarray:
        """Logits for one state [d] -> [A] (numpy) or a batch [N, d] -> [N, A] (jitted)."""
        x, single = self._states(obs)
        if single:
            return np.array(
                [sum((r.weight for r in rules if r.holds(x)[0]), 0.0) for rules in self.actions], np.float64
            )
        return np.asarray(_batch_logits(self.ensemble, jnp.asarray(x)))

    def probabilities(self, obs) -> np.ndarray:
        z = self.logits(obs)
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    def act(self, obs):
        """Greedy action (lowest index on ties): int for one state, int array for a batch."""
        a = np.argmax(self.logits(obs), axis=-1)
        return int(a) if np.ndim(a) == 0 else a.astype(np.int64)

    def sample(self, obs, rng: np.random.Generator | None = None):
        """An action drawn from the softmax policy (numpy ``rng``)."""
        rng = rng if rng is not None else np.random.default_rng()
        p = np.atleast_2d(self.probabilities(obs))
        draws = np.array([rng.choice(len(row), p=row) for row in p])
        return int(draws[0]) if np.ndim(obs) == 1 else draws

    def explain(self, obs) -> dict[str, Any]:
        """Which rules fire for one state [d], their contributions, logits, probabilities, action."""
        x, single = self._states(obs)
        if not single:
            raise ValueError("obs: explain takes one state [d]")
        fired = []
        for a, rules in enumerate(self.actions):
            for r in rules:
                if r.holds(x)[0]:
                    fired.append({"action": self.action_names[a], "weight": r.weight, "rule": _conditions_json(r, self.feature_names)})
        logits = self.logits(obs)
        action = int(np.argmax(logits))
        return {
            "state": [float(v) for v in np.asarray(obs, np.float64)],
            "logits": [float(v) for v in logits],
            "probabilities": [float(v) for v in self.probabilities(obs)],
            "action": action,
            "action_name": self.action_names[action],
            "fired": fired,
        }

    def complexity(self) -> dict[str, int]:
        """Rules, conditions, parameters (one per weight and one per threshold)."""
        rules = sum(len(a) for a in self.actions)
        conditions = sum(len(r.conditions) for a in self.actions for r in a)
        return {"rules": rules, "conditions": conditions, "parameters": rules + conditions}

    # ----- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "env": self.env,
            "feature_names": list(self.feature_names),
            "action_names": list(self.action_names),
            "actions": [
                {"name": name, "rules": [{"weight": _float32_json(r.weight), "conditions": _conditions_json(r, self.feature_names)} for r in rules]}
                for name, rules in zip(self.action_names, self.actions)
            ],
            "producer": _producer(),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    def save(self, path: str | os.PathLike) -> None:
        write_text_atomic(path, self.to_json() + "\n")

    @classmethod
    def from_dict(cls, data: Any) -> RulePolicy:
        return _parse_policy(data)

    @classmethod
    def load(cls, path: str | os.PathLike) -> RulePolicy:
        """Read and validate a policy file; any problem raises ``PolicyFormatError`` naming it."""
        try:
            text = open(path, encoding="utf-8").read()
        except OSError as e:
            raise PolicyFormatError(f"policy: cannot read {path}: {e.strerror}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise PolicyFormatError(f"policy: {path} is not valid JSON ({e.msg} at line {e.lineno})") from None
        return _parse_policy(data)


def _float32_json(value: float) -> float:
    """The shortest decimal that reads back as the same float32."""
    return float(format_number(value))


def _conditions_json(rule: Rule, feature_names: Sequence[str]) -> list[dict[str, Any]]:
    return [
        {"feature": feature_names[c.feature], "index": c.feature, "op": c.op, "threshold": _float32_json(c.threshold)}
        for c in rule.conditions
    ]


@jax.jit
def _batch_logits(ensemble, x):
    return rules_lib.logits(ensemble, x)


def _to_ensemble(actions: Sequence[Sequence[Rule]]) -> rules_lib.RuleEnsemble:
    num_k = max([len(a) for a in actions] + [1])
    num_c = max([len(r.conditions) for a in actions for r in a] + [1])
    ens = jax.device_get(rules_lib.empty_ensemble(len(actions), num_k, num_c))
    arrays = {name: np.array(getattr(ens, name)) for name in ("features", "thresholds", "signs", "cond_mask", "weights", "rule_mask")}
    for a, rules in enumerate(actions):
        for k, r in enumerate(rules):
            arrays["weights"][a, k] = r.weight
            arrays["rule_mask"][a, k] = True
            for c, cond in enumerate(r.conditions):
                arrays["features"][a, k, c] = cond.feature
                arrays["thresholds"][a, k, c] = cond.threshold
                arrays["signs"][a, k, c] = 1.0 if cond.op == "<=" else -1.0
                arrays["cond_mask"][a, k, c] = True
    return rules_lib.RuleEnsemble(**{k: jnp.asarray(v) for k, v in arrays.items()})


def _expect(cond: bool, message: str) -> None:
    if not cond:
        raise PolicyFormatError(f"policy: {message}")


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _parse_policy(data: Any) -> RulePolicy:
    _expect(isinstance(data, dict), "expected a JSON object at the top level")
    _expect("format" in data, "missing key 'format'")
    _expect(data["format"] == FORMAT, f"format: expected {FORMAT!r}, got {data['format']!r}")
    for key in ("env", "feature_names", "action_names", "actions"):
        _expect(key in data, f"missing key {key!r}")
    _expect(isinstance(data["env"], str), "env: expected a string")
    features, names = data["feature_names"], data["action_names"]
    _expect(isinstance(features, list) and all(isinstance(f, str) for f in features) and features, "feature_names: expected a non-empty list of strings")
    _expect(isinstance(names, list) and all(isinstance(n, str) for n in names) and names, "action_names: expected a non-empty list of strings")
    actions = data["actions"]
    _expect(isinstance(actions, list) and len(actions) == len(names), f"actions: expected a list of {len(names)} actions (one per action name)")
    parsed = []
    for a, action in enumerate(actions):
        where = f"actions[{a}]"
        _expect(isinstance(action, dict), f"{where}: expected an object")
        _expect(action.get("name") == names[a], f"{where}.name: expected {names[a]!r}, got {action.get('name')!r}")
        _expect(isinstance(action.get("rules"), list), f"{where}.rules: expected a list")
        rules = []
        for k, rule in enumerate(action["rules"]):
            rw = f"{where}.rules[{k}]"
            _expect(isinstance(rule, dict), f"{rw}: expected an object")
            _expect(_finite_number(rule.get("weight")), f"{rw}.weight: expected a finite number, got {rule.get('weight')!r}")
            _expect(isinstance(rule.get("conditions"), list), f"{rw}.conditions: expected a list")
            conditions = []
            for c, cond in enumerate(rule["conditions"]):
                cw = f"{rw}.conditions[{c}]"
                _expect(isinstance(cond, dict), f"{cw}: expected an object")
                index = cond.get("index")
                _expect(isinstance(index, int) and not isinstance(index, bool) and 0 <= index < len(features),
                        f"{cw}.index: expected an integer in [0, {len(features) - 1}], got {index!r}")
                _expect(cond.get("feature") == features[index], f"{cw}.feature: expected {features[index]!r} (feature_names[{index}]), got {cond.get('feature')!r}")
                _expect(cond.get("op") in ("<=", ">="), f"{cw}.op: expected '<=' or '>=', got {cond.get('op')!r}")
                _expect(_finite_number(cond.get("threshold")), f"{cw}.threshold: expected a finite number, got {cond.get('threshold')!r}")
                conditions.append(Condition(index, cond["op"], float(cond["threshold"])))
            rules.append(Rule(float(rule["weight"]), tuple(conditions)))
        parsed.append(rules)
    return RulePolicy(data["env"], features, names, parsed)
