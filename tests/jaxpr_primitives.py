"""What a traced program computes: its primitives, counted through every nested jaxpr."""

from collections import Counter


def primitive_counts(jaxpr) -> Counter:
    """How often each primitive occurs in ``jaxpr`` and in every jaxpr nested in its equations
    (scan and while bodies, cond branches, jitted calls), a nested jaxpr counted once per equation
    that calls it."""
    counts = Counter()
    for eqn in jaxpr.eqns:
        counts[eqn.primitive.name] += 1
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    counts += primitive_counts(inner)
    return counts
