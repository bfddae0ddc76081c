"""Pictures of a rule policy (matplotlib, written to PNG files).

* ``region_plot``: the paper's Figure 2 style view of two chosen features: one panel per action
  with its logit over the plane and the boxes where its rules fire, and a last panel of the
  greedy action. The other features are fixed at one state, or marginalised over a sample of
  states (visited states): each grid point is evaluated with every sample state's other
  features, the panels then show the mean logit and the action that wins most often.
* ``contribution_plot``: for one state, a bar per fired rule of each action (its weight), and
  the action's total, which is its logit.
* ``hvac_week_plot``: when each rule of an HVAC policy fires along a trajectory, next to the
  temperatures and the chosen setpoints (Figure 3 of the NSAC paper);
* ``hvac_plot``: an HVAC policy's heating and cooling setpoints against the hour of the day and
  the outdoor temperature (other features fixed or marginalised as above).

Figures have fixed sizes in pixels (documented per function) so that callers can check them.
"""

from __future__ import annotations

import io
import re
import textwrap
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from nsac_jax.core.rule_text import Condition, Rule, canonical_rules, format_conditions, simplify
from nsac_jax.policies.policy import RulePolicy, batch_logits
from nsac_jax.util.files import write_bytes_atomic

DPI = 100
PANEL_INCHES = (4.0, 3.4)
MAX_STATES = 256  # sample states used when marginalising (an even subsample of a larger sample)


def feature_index(policy: RulePolicy, feature: int | str) -> int:
    """The index of ``feature`` (a name or an index) in the policy's features."""
    if isinstance(feature, str):
        if feature not in policy.feature_names:
            raise ValueError(f"feature: unknown {feature!r}; the policy's features are {', '.join(policy.feature_names)}")
        return policy.feature_names.index(feature)
    if not 0 <= feature < len(policy.feature_names):
        raise ValueError(f"feature: index {feature} out of range [0, {len(policy.feature_names) - 1}]")
    return int(feature)


def top_features(policy: RulePolicy, count: int = 2) -> list[int]:
    """The ``count`` features with the largest total |weight| of the canonical rules testing them
    (ties: lower index first; unused features fill up)."""
    score = np.zeros(len(policy.feature_names))
    for rules in policy.actions:
        for r in canonical_rules(rules):
            for f in {c.feature for c in r.conditions}:
                score[f] += abs(r.weight)
    return [int(i) for i in np.argsort(-score, kind="stable")[:count]]


def _base_states(policy: RulePolicy, states, fixed) -> tuple[np.ndarray, str]:
    """The states whose other features are used ([S, d]) and a caption saying which."""
    d = len(policy.feature_names)
    if fixed is not None:
        base = np.asarray(fixed, np.float32).reshape(1, -1)
        if base.shape[1] != d:
            raise ValueError(f"fixed: expected {d} values, got {base.shape[1]}")
        return base, "other features fixed at " + ", ".join(
            f"{n}={v:.3g}" for n, v in zip(policy.feature_names, base[0]))
    if states is None:
        return np.zeros((1, d), np.float32), "other features fixed at 0"
    x = np.asarray(states, np.float32)
    if x.ndim != 2 or x.shape[1] != d or len(x) == 0:
        raise ValueError(f"states: expected shape [N, {d}] with N >= 1, got {x.shape}")
    if d == 2:
        return x[:1], "no other features"
    if len(x) > MAX_STATES:
        x = x[np.linspace(0, len(x) - 1, MAX_STATES).round().astype(int)]
    return x, f"other features marginalised over {len(x)} sample states"


def _bounds(policy: RulePolicy, feature: int, states) -> tuple[float, float]:
    """Plot range of one feature: the sample's range, else the span of its thresholds, padded."""
    if states is not None:
        v = np.asarray(states, np.float64)[:, feature]
        lo, hi = float(v.min()), float(v.max())
    else:
        t = [c.threshold for rules in policy.actions for r in rules for c in r.conditions if c.feature == feature]
        lo, hi = (min(t), max(t)) if t else (-1.0, 1.0)
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(lo), 1.0) * 0.5
    return lo - pad, hi + pad


@jax.jit
def _grid_stats(ensemble, base: jax.Array, grid: jax.Array, ix: jax.Array, iy: jax.Array):
    """Mean logits and win fractions over base states.

    base [S, d], grid [G, 2] values of features ix, iy -> (mean logits [G, A], fraction of base
    states for which each action is the greedy one [G, A]).
    """

    def one(state):
        x = jnp.broadcast_to(state, (grid.shape[0], state.shape[0]))
        x = x.at[:, ix].set(grid[:, 0]).at[:, iy].set(grid[:, 1])
        z = batch_logits(ensemble, x)
        return z, jax.nn.one_hot(jnp.argmax(z, axis=-1), z.shape[-1])

    z, wins = jax.lax.map(one, base)
    return z.mean(axis=0), wins.mean(axis=0)


def _evaluate_grid(policy, ix, iy, xs, ys, base):
    gx, gy = np.meshgrid(xs, ys)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)
    z, wins = _grid_stats(policy.ensemble, jnp.asarray(base), jnp.asarray(grid), jnp.int32(ix), jnp.int32(iy))
    shape = (len(ys), len(xs), -1)
    return np.asarray(z).reshape(shape), np.asarray(wins).reshape(shape)


def _figure(cols: int, rows: int, panel=PANEL_INCHES):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(panel[0] * cols, panel[1] * rows), dpi=DPI)
    return fig, fig.subplots(rows, cols, squeeze=False)


def _save(fig, path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)


def _action_colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def _rule_box(rule: Rule, ix: int, iy: int, xlim, ylim):
    """The rectangle (x0, x1, y0, y1) where the rule's conditions on ix, iy hold (clipped to the
    plot), whether it depends on other features too; None if it tests neither feature or its
    box is empty."""
    r = simplify(rule)
    box = [xlim[0], xlim[1], ylim[0], ylim[1]]
    tests_plane, other = False, False
    for c in r.conditions:
        if c.feature in (ix, iy):
            tests_plane = True
            j = 0 if c.feature == ix else 2
            if c.op == ">=":
                box[j] = max(box[j], c.threshold)
            else:
                box[j + 1] = min(box[j + 1], c.threshold)
        else:
            other = True
    if not tests_plane or box[0] >= box[1] or box[2] >= box[3]:
        return None
    return box, other


def region_plot(policy: RulePolicy, x_feature: int | str, y_feature: int | str, path, *,
                states: np.ndarray | None = None, fixed: Sequence[float] | None = None,
                bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
                resolution: int = 160) -> Path:
    """Figure 2 style region plot of features ``x_feature`` and ``y_feature`` -> ``path`` (PNG).

    One panel per action: its (mean) logit over the plane (diverging colours, 0 white) and, for
    each of its canonical rules that tests these features, the box where those tests hold
    (solid: the rule tests nothing else, so it fires in the whole box; dashed: it also tests other
    features), red for positive and blue for negative weights. Last panel: the greedy action (with
    ``states``, the action that wins for most sample states, paler where fewer agree) with the
    sample states drawn as dots. Other features: ``fixed`` [d] if given, else marginalised over
    ``states`` [N, d] (at most ``MAX_STATES`` of them), else 0. ``bounds``: ((x0, x1), (y0, y1)),
    default the sample's range or the thresholds' span. Size: 4 panels a row of 400 x 340 pixels.
    """
    ix, iy = feature_index(policy, x_feature), feature_index(policy, y_feature)
    if ix == iy:
        raise ValueError("region_plot: choose two different features")
    base, caption = _base_states(policy, states, fixed)
    xlim, ylim = bounds if bounds is not None else (_bounds(policy, ix, states), _bounds(policy, iy, states))
    xs, ys = np.linspace(*xlim, resolution), np.linspace(*ylim, resolution)
    z, wins = _evaluate_grid(policy, ix, iy, xs, ys, base)
    num_actions = len(policy.action_names)
    panels = num_actions + 1
    cols = min(panels, 4)
    rows = -(-panels // cols)
    fig, axes = _figure(cols, rows)
    names = policy.feature_names
    vmax = max(float(np.abs(z).max()), 1e-6)
    extent = (xlim[0], xlim[1], ylim[0], ylim[1])
    for a, name in enumerate(policy.action_names):
        ax = axes.flat[a]
        im = ax.imshow(z[..., a], origin="lower", extent=extent, aspect="auto", cmap="RdBu_r", vmin=-vmax, vmax=vmax)
        for rule in canonical_rules(policy.actions[a]):
            got = _rule_box(rule, ix, iy, xlim, ylim)
            if got is None:
                continue
            (x0, x1, y0, y1), other = got
            ax.add_patch(_rectangle((x0, y0), x1 - x0, y1 - y0, rule.weight, vmax, other))
        ax.set_title(f"{name}: {'mean ' if len(base) > 1 else ''}logit", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    ax = axes.flat[num_actions]
    colors = np.array(_action_colors(num_actions))
    winner = wins.argmax(axis=-1)
    rgba = colors[winner].copy()
    rgba[..., 3] = 0.25 + 0.75 * wins.max(axis=-1)
    ax.imshow(rgba, origin="lower", extent=extent, aspect="auto")
    if states is not None and fixed is None:
        ax.scatter(base[:, ix], base[:, iy], s=3, c="k", alpha=0.4, linewidths=0)
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=colors[a], label=n) for a, n in enumerate(policy.action_names)],
              fontsize=6, loc="best", framealpha=0.7)
    ax.set_title("greedy action" + (" (most often)" if len(base) > 1 else ""), fontsize=9)
    for ax in axes.flat[:panels]:
        ax.set_xlim(xlim)
        ax.set_ylim(ylim)
        ax.set_xlabel(names[ix], fontsize=8)
        ax.set_ylabel(names[iy], fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[panels:]:
        ax.axis("off")
    fig.suptitle(f"{policy.env}: rules over {names[ix]} x {names[iy]} ({caption})", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return _save(fig, path)


def _rectangle(xy, width, height, weight, vmax, other):
    from matplotlib.patches import Rectangle

    return Rectangle(xy, width, height, fill=False, edgecolor="#b2182b" if weight > 0 else "#2166ac",
                     linewidth=0.6 + 2.4 * min(abs(weight) / vmax, 1.0), linestyle="--" if other else "-")


def contribution_plot(policy: RulePolicy, state: Sequence[float], path) -> Path:
    """Bar chart of the rule contributions for one state [d] -> ``path`` (PNG).

    One panel per action, one below the other, ordered by logit: a bar per fired rule (its
    weight, labelled with its simplified conditions) and a black bar for the total, which is the
    action's logit; the title gives the probability and marks the chosen action. Size: 1000
    pixels wide, each panel 60 + 40 * (most bars in a panel, total included) pixels high.
    """
    info = policy.explain(state)
    names = policy.action_names
    fired = [[f for f in info["fired"] if f["action"] == n] for n in names]
    order = sorted(range(len(names)), key=lambda a: (-info["logits"][a], a))
    bars = max(len(f) for f in fired) + 1
    fig, axes = _figure(1, len(names), panel=(10.0, 0.6 + 0.4 * bars))
    span = max([abs(f["weight"]) for f in info["fired"]] + [abs(v) for v in info["logits"]] + [1e-6])
    for ax, a in zip(axes.flat, order):
        labels, values, colors = [], [], []
        for f in sorted(fired[a], key=lambda f: -abs(f["weight"])):
            rule = Rule(f["weight"], tuple(_condition(c) for c in f["rule"]))
            labels.append(textwrap.shorten(format_conditions(simplify(rule).conditions, policy.feature_names), 110))
            values.append(f["weight"])
            colors.append("#b2182b" if f["weight"] > 0 else "#2166ac")
        labels.append("total = logit")
        values.append(info["logits"][a])
        colors.append("black")
        y = np.arange(len(values))[::-1]
        ax.barh(y, values, color=colors, height=0.6)
        ax.set_yticks(y, labels, fontsize=7)
        ax.axvline(0, color="grey", linewidth=0.8)
        ax.set_xlim(-1.15 * span, 1.15 * span)
        ax.set_ylim(-0.7, bars - 0.3)
        ax.tick_params(axis="x", labelsize=7)
        chosen = "  <- chosen" if a == info["action"] else ""
        ax.set_title(f"{names[a]}: logit {info['logits'][a]:+.4f}, p = {info['probabilities'][a]:.3f}{chosen}", fontsize=9)
    state_text = ", ".join(f"{n}={v:.4g}" for n, v in zip(policy.feature_names, info["state"]))
    fig.suptitle(textwrap.shorten(f"{policy.env}: rule contributions at {state_text}", 160), fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.25 / fig.get_figheight()))
    return _save(fig, path)


def _condition(c) -> Condition:
    return Condition(c["index"], c["op"], c["threshold"])


_SETPOINTS = re.compile(r"^heat(-?[\d.]+)_cool(-?[\d.]+)$")


def hvac_setpoints(policy: RulePolicy) -> np.ndarray:
    """Heating and cooling setpoints [A, 2] (degrees C) parsed from action names ``heat{h}_cool{c}``."""
    out = []
    for name in policy.action_names:
        m = _SETPOINTS.match(name)
        if m is None:
            raise ValueError(f"hvac_plot: action {name!r} is not of the form heat<h>_cool<c>")
        out.append((float(m.group(1)), float(m.group(2))))
    return np.array(out)


def hvac_plot(policy: RulePolicy, path, *, states: np.ndarray | None = None,
              fixed: Sequence[float] | None = None, temperature_range: tuple[float, float] | None = None,
              resolution: int = 96) -> Path:
    """An HVAC policy against the hour of the day and the outdoor temperature -> ``path`` (PNG).

    Three panels over hour (0-24) x outdoor temperature: the heating setpoint and the cooling
    setpoint of the greedy action (with ``states``: averaged over the sample states, whose other
    features are used), and the action chosen most often. Needs features ``hour`` and
    ``outdoor_temperature`` and actions named ``heat<h>_cool<c>``. Size: 1200 x 340 pixels.
    """
    ih, it = feature_index(policy, "hour"), feature_index(policy, "outdoor_temperature")
    setpoints = hvac_setpoints(policy)
    base, caption = _base_states(policy, states, fixed)
    tlim = temperature_range or (_bounds(policy, it, states) if states is not None else (-10.0, 40.0))
    hours = np.linspace(0.0, 23.99, resolution)
    temps = np.linspace(*tlim, resolution)
    _, wins = _evaluate_grid(policy, ih, it, hours, temps, base)
    fig, axes = _figure(3, 1)
    extent = (0, 24, tlim[0], tlim[1])
    for ax, j, title, cmap in ((axes[0, 0], 0, "heating setpoint (C)", "Reds"), (axes[0, 1], 1, "cooling setpoint (C)", "Blues_r")):
        im = ax.imshow(wins @ setpoints[:, j], origin="lower", extent=extent, aspect="auto", cmap=cmap,
                       vmin=setpoints[:, j].min(), vmax=setpoints[:, j].max())
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        ax.set_title(title + (" (mean)" if len(base) > 1 else ""), fontsize=9)
    ax = axes[0, 2]
    colors = np.array(_action_colors(len(policy.action_names)))
    ax.imshow(colors[wins.argmax(axis=-1)], origin="lower", extent=extent, aspect="auto")
    used = np.unique(wins.argmax(axis=-1))
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=colors[a], label=policy.action_names[a]) for a in used], fontsize=6, loc="best", framealpha=0.7)
    ax.set_title("greedy action" + (" (most often)" if len(base) > 1 else ""), fontsize=9)
    for ax in axes.flat:
        ax.set_xlabel("hour of day", fontsize=8)
        ax.set_ylabel("outdoor temperature (C)", fontsize=8)
        ax.set_xticks(range(0, 25, 6))
        ax.tick_params(labelsize=7)
    fig.suptitle(f"{policy.env}: policy vs time of day and outdoor temperature ({caption})", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return _save(fig, path)


def rule_firing(policy: RulePolicy, states: np.ndarray) -> list[tuple[tuple[Condition, ...], list[tuple[int, float]], np.ndarray]]:
    """Where each rule of the canonical form (the rules ``nsac rules`` prints) holds along
    ``states [T, d]``: one ``(conditions, [(action index, weight), ...], fires bool [T])`` per
    distinct conjunction, in the order they first appear over the actions (a shared rule basis's
    rule is one row with a weight per action, not one row per action)."""
    x = np.asarray(states, np.float32)
    rows: dict[tuple[Condition, ...], list[tuple[int, float]]] = {}
    for a, action_rules in enumerate(policy.canonical().actions):
        for r in action_rules:
            rows.setdefault(tuple(r.conditions), []).append((a, r.weight))
    return [(conditions, weights, Rule(0.0, conditions).holds(x)) for conditions, weights in rows.items()]


def hvac_week_plot(policy: RulePolicy, states: np.ndarray, path, *, title: str = "") -> Path:
    """When each rule of an HVAC policy fires along a trajectory (the paper's Figure 3) -> ``path``.

    ``states [T, d]``: consecutive observations (e.g. a simulated week, 672 steps). Top panel:
    outdoor and zone air temperatures with the heating and cooling setpoints of the greedy action
    in each state; bottom panel: one row per distinct rule of the canonical form (the rules ``nsac
    rules`` prints; ``rule_firing``), labelled with its conditions and its action's weight (or,
    for a conjunction several actions weigh, a shared basis's rule or the same conditions in two
    actions' lists, their number and largest |weight|), marked where it holds."""
    from matplotlib.figure import Figure

    states = np.asarray(states, np.float32)
    names = policy.feature_names
    rules = rule_firing(policy, states)
    fig = Figure(figsize=(10, 3 + 0.22 * max(len(rules), 4)), dpi=DPI)
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, max(1, len(rules) / 6)]})
    colors = _action_colors(len(policy.action_names))
    hours = np.arange(len(states)) * 0.25
    for i, name in enumerate(names):
        if name == "outdoor_temperature" or name.endswith("air_temperature"):
            top.plot(hours, states[:, i], lw=0.8 if name.endswith("air_temperature") else 1.2, label=name)
    setpoints = hvac_setpoints(policy)[policy.act(states)]
    top.step(hours, setpoints[:, 0], where="post", color="tab:red", lw=1.5, label="heating setpoint")
    top.step(hours, setpoints[:, 1], where="post", color="tab:blue", lw=1.5, label="cooling setpoint")
    top.set_ylabel("degrees C")
    top.legend(fontsize=6, ncol=3, loc="upper right")
    top.set_title(title)
    labels = []
    for row, (conditions, weights, fires) in enumerate(rules):
        color = colors[weights[0][0]] if len(weights) == 1 else "black"
        bottom.scatter(hours[fires], np.full(fires.sum(), row), s=2, marker="|", color=color)
        acting = (f"{policy.action_names[weights[0][0]]} {weights[0][1]:+.2f}" if len(weights) == 1
                  else f"{len(weights)} actions, max |w| {max(abs(w) for _, w in weights):.2f}")
        labels.append(textwrap.shorten(f"{format_conditions(conditions, names, 2)}: {acting}", 90))
    bottom.set_yticks(range(len(rules)), labels, fontsize=6)
    bottom.set_ylim(len(rules) - 0.5, -0.5)
    bottom.set_xlabel("hours")
    fig.tight_layout()
    return _save(fig, path)


def most_informative_state(policy: RulePolicy, states: np.ndarray) -> np.ndarray:
    """The sample state [d] at which the most rules fire (the first such): a default to explain."""
    x = np.asarray(states, np.float32)
    fired = sum(r.holds(x).astype(int) for rules in policy.actions for r in rules)
    return x[int(np.argmax(fired))] if np.ndim(fired) else x[0]


def write_plots(policy: RulePolicy, out_dir, *, states: np.ndarray | None = None,
                fixed: Sequence[float] | None = None, features: Sequence[int | str] | None = None,
                state: Sequence[float] | None = None) -> list[Path]:
    """What ``nsac rules --plot DIR`` writes: ``regions_<x>_<y>.png`` (``features``, default the
    two most used), ``contributions.png`` (at ``state``, default the sample state where most
    rules fire, else ``fixed`` or 0) and, for HVAC policies, ``hvac.png``. -> the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = len(policy.feature_names)
    written = []
    if d >= 2:
        ix, iy = (feature_index(policy, f) for f in features) if features else top_features(policy)
        names = policy.feature_names
        written.append(region_plot(policy, ix, iy, out / f"regions_{names[ix]}_{names[iy]}.png", states=states, fixed=fixed))
    if state is None:
        if states is not None:
            state = most_informative_state(policy, states)
        else:
            state = fixed if fixed is not None else np.zeros(d)
    written.append(contribution_plot(policy, state, out / "contributions.png"))
    if {"hour", "outdoor_temperature"} <= set(policy.feature_names):
        written.append(hvac_plot(policy, out / "hvac.png", states=states, fixed=fixed))
    return written
