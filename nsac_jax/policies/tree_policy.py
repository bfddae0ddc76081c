"""``TreePolicy``: one hard decision-tree policy (SYMPOL's GradTree, D-SDT's discretised tree) with
its ``nsac-tree/1`` file, text, explanations, node counting and a standard-library export.

**File format ``nsac-tree/1``** (the dense tree exactly as learned, heap order as in
:mod:`nsac_jax.core.trees`)::

    {"format": "nsac-tree/1", "env": "CartPole-v1",
     "feature_names": [...], "action_names": [...], "depth": 7,
     "feature": [I ints], "threshold": [I floats], "leaf_logits": [[A floats], ... L rows],
     "feature_bounds": [[low or null, high or null], ... d rows],
     "producer": "nsac_jax 0.1.0"}

with ``I = 2^depth - 1`` and ``L = 2^depth``. At internal node ``i`` a state goes left when
``float32(x[feature[i]]) <= threshold[i]`` (float32), else right; the logits are the reached
leaf's; the greedy action is their arg-max (lowest index on ties), the stochastic policy their
softmax. Thresholds and logits are float32 values, written as the shortest decimals that read
back as them. ``feature_bounds`` (optional; the learners write it) is each feature's closed range
in the env's observation space, ``null`` where a side is unbounded.

**Size.** :meth:`TreePolicy.pruned` removes what cannot matter to the greedy policy: a branch
no state reaches (its path, within the ``feature_bounds``, bounds a feature from both sides with
no room left, as SYMPOL prunes splits outside the observation space) and a split whose
two sides are leaves of the same action (bottom-up, so whole redundant subtrees fold). ``nodes``
is SYMPOL's count, internal plus leaf nodes of the pruned tree; ``parameters`` counts, as for the
rule policies, one per split threshold plus one per leaf.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nsac_jax.core.rule_text import format_number
from nsac_jax.core.trees import depth_of
from nsac_jax.policies.export import FLOAT32_SOURCE
from nsac_jax.policies.policy import PolicyFormatError, producer
from nsac_jax.util.files import write_text_atomic

FORMAT = "nsac-tree/1"


@dataclass(frozen=True)
class Leaf:
    """A leaf of the pruned tree: the greedy ``action`` and the dense ``leaf`` index it came from
    (the first one, where equal leaves were merged)."""

    action: int
    leaf: int


@dataclass(frozen=True)
class Split:
    """A split of the pruned tree: left when ``x[feature] <= threshold``."""

    feature: int
    threshold: float
    left: Leaf | Split
    right: Leaf | Split


def space_bounds(space) -> list[tuple[float | None, float | None]] | None:
    """Each feature's closed range in a gymnax ``Box`` observation space (None for a side at or
    beyond 1e30, e.g. gymnax's float32-max velocity bounds); None for a space without ``low`` and
    ``high``."""
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or high is None:
        return None
    shape = space.shape
    low, high = (np.broadcast_to(np.asarray(v, np.float64), shape).reshape(-1) for v in (low, high))
    side = lambda v: float(v) if np.isfinite(v) and abs(v) < 1e30 else None  # noqa: E731
    return [(side(lo), side(hi)) for lo, hi in zip(low, high)]


def count_nodes(node: Leaf | Split) -> tuple[int, int]:
    """(internal nodes, leaves) of a pruned tree."""
    if isinstance(node, Leaf):
        return 0, 1
    li, ll = count_nodes(node.left)
    ri, rl = count_nodes(node.right)
    return li + ri + 1, ll + rl


class TreePolicy:
    """A loaded or trained hard tree: dense ``feature [I]``, ``threshold [I]`` (float32) and
    ``leaf_logits [L, A]`` (float32), with the env's feature and action names."""

    def __init__(self, env: str, feature_names: Sequence[str], action_names: Sequence[str], feature, threshold,
                 leaf_logits, feature_bounds: Sequence[tuple[float | None, float | None]] | None = None):
        self.env = env
        self.feature_bounds = None if feature_bounds is None else tuple(
            (None if lo is None else float(lo), None if hi is None else float(hi)) for lo, hi in feature_bounds)
        self.feature_names = tuple(feature_names)
        self.action_names = tuple(action_names)
        self.feature = np.asarray(feature, np.int64)
        self.threshold = np.asarray(threshold, np.float32)
        self.leaf_logits = np.asarray(leaf_logits, np.float32)
        self.depth = depth_of(self.feature.shape[0])

    @classmethod
    def from_tree(cls, tree, spec, feature_bounds=None) -> TreePolicy:
        """From a ``core.trees.HardTree`` (one seed's arrays), the env's ``EnvSpec`` and its
        observation ranges (:func:`space_bounds`)."""
        return cls(spec.id, spec.feature_names, spec.action_names, np.asarray(tree.feature),
                   np.asarray(tree.threshold), np.asarray(tree.leaf_logits), feature_bounds)

    # -- acting -------------------------------------------------------------------------

    def _states(self, obs) -> tuple[np.ndarray, bool]:
        x = np.asarray(obs, np.float32)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.shape[-1] != len(self.feature_names):
            raise ValueError(f"state: expected {len(self.feature_names)} values, got {x.shape[-1]}")
        return x, single

    def leaf_index(self, obs) -> np.ndarray:
        """Leaf reached by each state: [M, d] -> [M] (or an int for one state [d])."""
        x, single = self._states(obs)
        node = np.zeros(len(x), np.int64)
        for _ in range(self.depth):
            value = x[np.arange(len(x)), self.feature[node]]
            node = 2 * node + 1 + (value > self.threshold[node])
        leaf = node - self.feature.shape[0]
        return int(leaf[0]) if single else leaf

    def logits(self, obs) -> np.ndarray:
        return self.leaf_logits[self.leaf_index(obs)]

    def probabilities(self, obs) -> np.ndarray:
        z = self.logits(obs).astype(np.float64)
        e = np.exp(z - z.max(axis=-1, keepdims=True))
        return e / e.sum(axis=-1, keepdims=True)

    def act(self, obs, mask=None):
        """Greedy action(s) of obs [d] or [N, d], over the legal actions ``mask`` (same leading
        shape, [A]; None: all)."""
        logits = self.logits(obs)
        action = np.argmax(logits if mask is None else np.where(np.asarray(mask, bool), logits, -np.inf), axis=-1)
        return int(action) if np.ndim(action) == 0 else action

    # -- explanations ---------------------------------------------------------------------

    def path(self, state) -> list[dict[str, Any]]:
        """The splits a single state [d] passes through, root first."""
        x, _ = self._states(state)
        steps, node = [], 0
        for _ in range(self.depth):
            f, t = int(self.feature[node]), float(self.threshold[node])
            left = bool(x[0, f] <= self.threshold[node])
            steps.append({"node": node, "feature": self.feature_names[f], "index": f, "threshold": float(format_number(t)),
                          "value": float(x[0, f]), "op": "<=" if left else ">"})
            node = 2 * node + (1 if left else 2)
        return steps

    def explain(self, state, mask=None) -> dict[str, Any]:
        """``{"state", "logits", "probabilities", "action", "action_name", "leaf", "path"}`` of one
        state [d]; with the legal actions ``mask`` [A] the action is the best legal one and
        ``not_legal`` names the others."""
        action = self.act(state, mask)
        out = {"state": [float(v) for v in np.asarray(state, np.float32)],
               "logits": [float(v) for v in self.logits(state)],
               "probabilities": [float(v) for v in self.probabilities(state)],
               "action": action, "action_name": self.action_names[action], "leaf": self.leaf_index(state),
               "path": self.path(state)}
        if mask is not None:
            out["not_legal"] = [n for n, legal in zip(self.action_names, mask) if not legal]
        return out

    def describe(self, state, mask=None) -> str:
        e = self.explain(state, mask)
        lines = [f"action: {e['action_name']} (leaf {e['leaf']}, probability {e['probabilities'][e['action']]:.3f})",
                 "because:"]
        lines += [f"  {s['feature']} = {format_number(s['value'])} {s['op']} {format_number(s['threshold'])}"
                  for s in e["path"]]
        return "\n".join(lines)

    # -- size and text ---------------------------------------------------------------------

    def pruned(self) -> Leaf | Split:
        """The tree without unreachable branches and redundant splits (module docstring)."""
        internal = self.feature.shape[0]
        greedy = np.argmax(self.leaf_logits, axis=-1)

        def build(node: int, low: dict[int, float], high: dict[int, float]) -> Leaf | Split:
            if node >= internal:
                return Leaf(int(greedy[node - internal]), node - internal)
            f, t = int(self.feature[node]), float(self.threshold[node])
            left_ok = t > low.get(f, -math.inf)  # some x[f] in (low, high] has x[f] <= t
            right_ok = t < high.get(f, math.inf)  # ... and some has x[f] > t
            if not right_ok:
                return build(2 * node + 1, low, high)
            if not left_ok:
                return build(2 * node + 2, low, high)
            left = build(2 * node + 1, low, {**high, f: min(high.get(f, math.inf), t)})
            right = build(2 * node + 2, {**low, f: max(low.get(f, -math.inf), t)}, high)
            if isinstance(left, Leaf) and isinstance(right, Leaf) and left.action == right.action:
                return left
            return Split(f, t, left, right)

        low, high = {}, {}
        for f, (lo, hi) in enumerate(self.feature_bounds or ()):
            if lo is not None:  # x[f] >= lo: the open lower end just below it
                low[f] = float(np.nextafter(np.float32(lo), np.float32(-np.inf)))
            if hi is not None:
                high[f] = hi
        return build(0, low, high)

    def complexity(self) -> dict[str, int]:
        """``nodes`` (internal + leaves after pruning, SYMPOL's count), ``internal``, ``leaves``,
        ``parameters`` (one per split threshold plus one per leaf: equal to ``nodes``), ``depth``
        (of the dense tree)."""
        internal, leaves = count_nodes(self.pruned())
        return {"nodes": internal + leaves, "internal": internal, "leaves": leaves,
                "parameters": internal + leaves, "depth": self.depth}

    def text(self, raw: bool = False) -> str:
        """The pruned tree as nested if/else lines (``raw``: the dense tree, every node)."""
        root = self.pruned() if not raw else self._dense(0)
        lines: list[str] = []

        def emit(node, indent: str) -> None:
            if isinstance(node, Leaf):
                lines.append(f"{indent}{self.action_names[node.action]}")
                return
            lines.append(f"{indent}if {self.feature_names[node.feature]} <= {format_number(node.threshold)}:")
            emit(node.left, indent + "    ")
            lines.append(f"{indent}else:  # {self.feature_names[node.feature]} > {format_number(node.threshold)}")
            emit(node.right, indent + "    ")

        emit(root, "")
        return "\n".join(lines)

    def _dense(self, node: int) -> Leaf | Split:
        internal = self.feature.shape[0]
        if node >= internal:
            return Leaf(int(np.argmax(self.leaf_logits[node - internal])), node - internal)
        return Split(int(self.feature[node]), float(self.threshold[node]), self._dense(2 * node + 1), self._dense(2 * node + 2))

    def rules_text(self, raw: bool = False, states=None, sample: str = "") -> str:
        """What ``nsac rules`` prints: a size line and :meth:`text` (``states`` is not used: the
        thresholds are printed exactly)."""
        c = self.complexity()
        head = (f"decision tree for {self.env}: depth {self.depth}, {c['nodes']} nodes after pruning "
                f"({c['internal']} splits, {c['leaves']} leaves; dense: {2 ** (self.depth + 1) - 1})")
        return head + "\n" + self.text(raw)

    # -- files -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "env": self.env, "feature_names": list(self.feature_names),
                "action_names": list(self.action_names), "depth": self.depth,
                "feature": [int(f) for f in self.feature],
                "threshold": [float(format_number(t)) for t in self.threshold],
                "leaf_logits": [[float(format_number(v)) for v in row] for row in self.leaf_logits],
                **({} if self.feature_bounds is None else {"feature_bounds": [list(b) for b in self.feature_bounds]}),
                "producer": producer()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    def save(self, path: str | os.PathLike) -> None:
        write_text_atomic(path, self.to_json() + "\n")

    @classmethod
    def from_dict(cls, data: Any) -> TreePolicy:
        """Parse an ``nsac-tree/1`` mapping; anything else raises ``PolicyFormatError``."""
        _expect(isinstance(data, dict), f"expected a JSON object, got {type(data).__name__}")
        _expect(data.get("format") == FORMAT, f"expected format {FORMAT!r}, got {data.get('format')!r}")
        for key in ("env", "feature_names", "action_names", "depth", "feature", "threshold", "leaf_logits"):
            _expect(key in data, f"missing key {key!r}")
        names, actions = data["feature_names"], data["action_names"]
        _expect(isinstance(names, list) and names and all(isinstance(n, str) for n in names), "feature_names: expected a list of names")
        _expect(isinstance(actions, list) and actions and all(isinstance(n, str) for n in actions), "action_names: expected a list of names")
        depth = data["depth"]
        _expect(isinstance(depth, int) and not isinstance(depth, bool) and 1 <= depth <= 16, f"depth: expected an integer in [1, 16], got {depth!r}")
        internal = 2**depth - 1
        feature, threshold, leaves = data["feature"], data["threshold"], data["leaf_logits"]
        _expect(isinstance(feature, list) and len(feature) == internal
                and all(isinstance(f, int) and not isinstance(f, bool) and 0 <= f < len(names) for f in feature),
                f"feature: expected {internal} feature indices in [0, {len(names) - 1}]")
        _expect(isinstance(threshold, list) and len(threshold) == internal and all(_finite(t) for t in threshold),
                f"threshold: expected {internal} finite numbers")
        _expect(isinstance(leaves, list) and len(leaves) == internal + 1
                and all(isinstance(r, list) and len(r) == len(actions) and all(_finite(v) for v in r) for r in leaves),
                f"leaf_logits: expected {internal + 1} rows of {len(actions)} finite numbers")
        bounds = data.get("feature_bounds")
        _expect(bounds is None or (isinstance(bounds, list) and len(bounds) == len(names) and all(
            isinstance(b, list) and len(b) == 2 and all(v is None or _finite(v) for v in b)
            and (None in b or b[0] <= b[1]) for b in bounds)),
            f"feature_bounds: expected {len(names)} [low, high] pairs of finite numbers or null, low <= high")
        return cls(str(data["env"]), names, actions, feature, threshold, leaves, bounds)

    @classmethod
    def load(cls, path: str | os.PathLike) -> TreePolicy:
        try:
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        except OSError as e:
            raise PolicyFormatError(f"policy: cannot read {path}: {e.strerror}") from None
        except json.JSONDecodeError as e:
            raise PolicyFormatError(f"policy: {path} is not valid JSON ({e.msg} at line {e.lineno})") from None
        return cls.from_dict(data)


def _expect(cond: bool, message: str) -> None:
    if not cond:
        raise PolicyFormatError(f"policy: {message}")


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


EXPORT_TEMPLATE = '''"""Decision-tree policy for {env}, exported by {producer}. Standard library only.

A state goes left at node i when float32(obs[FEATURE[i]]) <= THRESHOLD[i], else right (children
2i+1 and 2i+2); logits() are the reached leaf's, act() their arg-max (lowest index on ties).
The tree, pruned ({nodes} nodes):

{text}
"""

import math
import struct

FEATURES = {features!r}
ACTIONS = {actions!r}
DEPTH = {depth}
FEATURE = {feature!r}
THRESHOLD = {threshold!r}
LEAF_LOGITS = {leaves!r}


''' + FLOAT32_SOURCE + '''

def logits(obs):
    if len(obs) != len(FEATURES):
        raise ValueError("expected %d values, got %d" % (len(FEATURES), len(obs)))
    node = 0
    for _ in range(DEPTH):
        node = 2 * node + (1 if _f32(obs[FEATURE[node]]) <= THRESHOLD[node] else 2)
    return list(LEAF_LOGITS[node - len(FEATURE)])


def act(obs):
    z = logits(obs)
    return max(range(len(z)), key=lambda a: (z[a], -a))
'''


def export_python(policy: TreePolicy) -> str:
    """A standalone module (standard library only) with ``FEATURES``, ``ACTIONS``, ``logits(obs)``
    and ``act(obs)``, deciding exactly as ``policy`` (thresholds and logits as exact float32 values)."""
    c = policy.complexity()
    return EXPORT_TEMPLATE.format(
        env=policy.env, producer=producer(), nodes=c["nodes"], text=policy.text().replace("\\", "\\\\"),
        features=list(policy.feature_names), actions=list(policy.action_names), depth=policy.depth,
        feature=[int(f) for f in policy.feature], threshold=[float(t) for t in policy.threshold],
        leaves=[[float(v) for v in row] for row in policy.leaf_logits])
