"""Plots are written, non-empty PNGs of the documented pixel size; ``nsac rules --plot`` writes them."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from policy_cases import random_policy, random_states

from nsac_jax import cli
from nsac_jax.core.rule_text import Condition, Rule
from nsac_jax.policies import plots
from nsac_jax.policies.canonical import SharedRule
from nsac_jax.policies.policy import RulePolicy


def png_size(path) -> tuple[int, int]:
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000
    return struct.unpack(">II", data[16:24])


def test_region_plot_fixed_and_marginalised(tmp_path):
    policy, x = random_policy(0), random_states(0)
    p1 = plots.region_plot(policy, "alpha", "beta", tmp_path / "m.png", states=x, resolution=40)
    p2 = plots.region_plot(policy, 0, 2, tmp_path / "f.png", fixed=x[0], resolution=40)
    for p in (p1, p2):
        assert png_size(p) == (4 * 400, 340)  # 3 actions + the greedy panel, one row
    with pytest.raises(ValueError, match="unknown 'delta'"):
        plots.region_plot(policy, "alpha", "delta", tmp_path / "x.png")


def test_contribution_plot(tmp_path):
    policy, x = random_policy(1), random_states(1)
    state = plots.most_informative_state(policy, x)
    info = policy.explain(state)
    bars = max(sum(f["action"] == a for f in info["fired"]) for a in policy.action_names) + 1
    path = plots.contribution_plot(policy, state, tmp_path / "c.png")
    assert png_size(path) == (1000, round(len(policy.action_names) * (60 + 40 * bars)))


def test_hvac_plot_against_hour_and_outdoor_temperature(tmp_path):
    from envs import hvac

    names = hvac.feature_names(1)
    hour, temp = names.index("hour"), names.index("outdoor_temperature")
    # warm: low heating setpoint; cold nights: heat to 21; occupied hours: cool to 23.25
    actions = [[] for _ in hvac.ACTION_NAMES]
    actions[0] = [Rule(2.0, (Condition(temp, ">=", 15.0),))]
    actions[9] = [Rule(3.0, (Condition(temp, "<=", 5.0), Condition(hour, "<=", 7.0)))]
    actions[7] = [Rule(2.5, (Condition(hour, ">=", 9.0), Condition(hour, "<=", 18.0)))]
    policy = RulePolicy("HVAC-1Zone-v0", names, hvac.ACTION_NAMES, actions)
    np.testing.assert_array_equal(plots.hvac_setpoints(policy)[[0, 9], 0], [12.0, 21.0])
    rng = np.random.default_rng(0)
    states = rng.uniform(0, 30, (64, len(names))).astype(np.float32)
    path = plots.hvac_plot(policy, tmp_path / "h.png", states=states, resolution=48)
    assert png_size(path) == (1200, 340)
    written = plots.write_plots(policy, tmp_path / "all", states=states)
    assert sorted(p.name for p in written) == ["contributions.png", "hvac.png",
                                               f"regions_{names[hour]}_{names[temp]}.png"]


def test_rules_plot_command(tmp_path, capsys):
    policy = random_policy(2)
    src = tmp_path / "p.json"
    policy.save(src)
    np.savetxt(tmp_path / "s.csv", random_states(2), delimiter=",", header="alpha,beta,gamma", comments="")
    argv = ["rules", "--policy", str(src), "--states", str(tmp_path / "s.csv"), "--plot", str(tmp_path / "out"),
            "--features", "gamma,alpha", "--state", "0,0.5,-0.25"]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert "no condition changes on 200 states" in captured.out
    for name in ("regions_gamma_alpha.png", "contributions.png"):
        assert png_size(tmp_path / "out" / name)[0] > 0 and name in captured.err


def test_hvac_week_plot_marks_where_each_rule_fires(tmp_path):
    """Figure 3's rows: each canonical rule's firing along a trajectory, against a pure-Python
    evaluation of its conditions; a week from September into October turns the summer rule off."""
    from test_imitate import seasonal_policy_file

    policy = RulePolicy.load(seasonal_policy_file(tmp_path / "seasonal.json"))
    names = policy.feature_names
    rng = np.random.default_rng(0)
    week = rng.uniform(0, 30, (7 * 96, len(names))).astype(np.float32)
    week[:, names.index("month")] = np.where(np.arange(7 * 96) < 3 * 96, 9.0, 10.0)
    firing = plots.rule_firing(policy, week)
    canonical = [(a, r) for a, rules in enumerate(policy.canonical().actions) for r in rules]
    assert sorted((a, w) for _, weights, _ in firing for a, w in weights) == sorted((a, r.weight) for a, r in canonical)
    for conditions, _, fires in firing:
        reference = [all((s[c.feature] <= c.threshold) if c.op == "<=" else (s[c.feature] >= c.threshold)
                         for c in conditions) for s in week.tolist()]
        np.testing.assert_array_equal(fires, reference)
    summer = [fires for conditions, _, fires in firing if conditions]
    assert len(summer) == 1 and summer[0].tolist() == [True] * (3 * 96) + [False] * (4 * 96)
    path = plots.hvac_week_plot(policy, week, tmp_path / "week.png", title="a week")
    width, height = png_size(path)
    assert width == 1000 and height > 300
    # a shared rule basis: one row per rule, whatever the number of actions it weighs
    num_actions = len(policy.action_names)
    shared = RulePolicy.from_shared(policy.env, names, policy.action_names, [
        SharedRule((), tuple(np.linspace(-1.0, 1.0, num_actions))),
        SharedRule((Condition(names.index("month"), ">=", 10.0),), tuple(0.1 * np.arange(num_actions) ** 2))])
    rows = plots.rule_firing(shared, week)
    assert len(rows) == 2 and all(len(weights) >= num_actions - 1 for _, weights, _ in rows)
    october = [fires for conditions, _, fires in rows if conditions]
    assert len(october) == 1 and october[0].tolist() == [False] * (3 * 96) + [True] * (4 * 96)
