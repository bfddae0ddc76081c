"""Export a ``RulePolicy`` as one standalone Python module (standard library only).

The module compares the state rounded to float32 (``struct``) with float32 thresholds written
as exact decimals, and sums the fired weights in float64, so its ``act`` agrees with the JAX
policy on every state.
"""

from __future__ import annotations

from nsac_jax.policy import RulePolicy

TEMPLATE = '''"""Rule policy for {env}, exported by {producer}. Standard library only."""

import math
import struct

FEATURES = {features!r}
ACTIONS = {actions!r}

# RULES[a] = list of (weight, [(feature_index, op, threshold), ...]); a rule holds when every
# condition holds; logit of action a = sum of the weights of its rules that hold.
RULES = {rules}


def _f32(v):
    return struct.unpack("f", struct.pack("f", float(v)))[0]


def logits(obs):
    """Logit of every action for one state (a sequence of {num_features} numbers)."""
    if len(obs) != len(FEATURES):
        raise ValueError("obs: expected %d values (%s), got %d" % (len(FEATURES), ", ".join(FEATURES), len(obs)))
    x = [_f32(v) for v in obs]
    out = []
    for rules in RULES:
        total = 0.0
        for weight, conditions in rules:
            if all((x[i] <= t) if op == "<=" else (x[i] >= t) for i, op, t in conditions):
                total += weight
        out.append(total)
    return out


def act(obs):
    """Greedy action index (lowest index on ties)."""
    z = logits(obs)
    return max(range(len(z)), key=lambda a: (z[a], -a))


def probabilities(obs):
    z = logits(obs)
    m = max(z)
    e = [math.exp(v - m) for v in z]
    s = sum(e)
    return [v / s for v in e]
'''


def export_python(policy: RulePolicy) -> str:
    """Source text of the standalone module."""
    import numpy as np

    def f32(v):
        return repr(float(np.float32(v)))

    lines = ["["]
    for rules in policy.actions:
        lines.append("    [")
        for r in rules:
            conds = ", ".join(f"({c.feature}, {c.op!r}, {f32(c.threshold)})" for c in r.conditions)
            lines.append(f"        ({f32(r.weight)}, [{conds}]),")
        lines.append("    ],")
    lines.append("]")
    from nsac_jax.policy import _producer

    return TEMPLATE.format(
        env=policy.env, producer=_producer(), features=list(policy.feature_names),
        actions=list(policy.action_names), rules="\n".join(lines), num_features=len(policy.feature_names),
    )
