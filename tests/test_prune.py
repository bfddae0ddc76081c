"""``nsac prune``: a rule that never fires where the policy goes is removed first, the written
policy never scores below the bound when measured as ``nsac eval`` measures it, and bad input
exits 2 with one line."""

from __future__ import annotations

import numpy as np
import pytest

from nsac_jax import cli
from nsac_jax.core.rule_text import Condition, Rule
from nsac_jax.policies.policy import RulePolicy
from nsac_jax.running.prune import decisions_changed, prune_policy
from nsac_jax.running.runner import evaluate_policy_file
from nsac_jax.util.errors import UsageError

ENV, EPISODES = "CartPole-v1", 8
# A two-rule CartPole policy (found by pruning a trained one) plus a rule that cannot fire:
# the episode ends long before the cart reaches x = 3.
REDUNDANT = (Condition(0, ">=", 3.0),)


def _policy() -> RulePolicy:
    import envs

    spec = envs.spec(ENV)
    right = [Rule(4.0461, (Condition(3, ">=", 0.1491517),)),
             Rule(0.6389, (Condition(2, ">=", -0.0002865117), Condition(3, ">=", -0.08895516), Condition(3, "<=", 0.2951723))),
             Rule(-9.0, REDUNDANT)]
    return RulePolicy(ENV, spec.feature_names, spec.action_names, [[], right])


def test_decisions_changed_counts_each_removal_against_the_target():
    outputs = np.array([[[0, 0], [1, 1]], [[0, 0], [1, 0]]], np.float32)  # [N=2, A=2, K=2]
    weights = np.array([[0.0, 0.0], [2.0, -3.0]])
    target = np.array([1, 1])
    keep = np.array([True, True])  # without rule 0 the logits are (0, -3) and (0, 0): both miss; without rule 1 none
    np.testing.assert_array_equal(decisions_changed(outputs, weights, keep, target), [2, 0])
    np.testing.assert_array_equal(decisions_changed(outputs, weights, np.array([True, False]), target), [2, 3])


def test_prune_removes_the_redundant_rule_first_and_never_scores_below_the_bound(tmp_path):
    policy = _policy()
    result = prune_policy(policy, ENV, max_drop=0.0, episodes=EPISODES, num_states=400)
    assert result.steps and result.steps[0].removed[0].conditions == REDUNDANT and result.steps[0].changed == (0,)
    assert result.bound == result.original_return
    assert result.policy.complexity()["parameters"] < policy.complexity()["parameters"]
    measured = evaluate_policy_file(result.policy, ENV, EPISODES, 0)["return_mean"]
    assert measured == result.return_mean >= result.bound
    assert all(REDUNDANT != r.conditions for r in result.policy.stored_rules())

    out = tmp_path / "small.json"
    assert cli.main(["prune", "--policy", str(_save(policy, tmp_path)), "--env", ENV, "--episodes", str(EPISODES),
                     "--states", "400", "--out", str(out)]) == 0
    assert RulePolicy.load(out).to_json() == result.policy.to_json()


def test_a_refit_that_changes_more_decisions_than_the_plain_removal_is_not_kept(monkeypatch):
    """The refit is kept only where it changes no more of the sample's greedy decisions than the
    removal without it (on HVAC the refit moved decisions and failed every removal); here a refit
    that flips every weight's sign must lose to the plain removal of the rule that never fires."""
    import nsac_jax.running.prune as prune

    monkeypatch.setattr(prune, "newton_refit", lambda weights, rule_mask, *args: -weights)
    policy = _policy()
    result = prune.prune_policy(policy, ENV, max_drop=0.0, episodes=EPISODES, num_states=400)
    assert result.steps and result.steps[0].removed[0].conditions == REDUNDANT
    assert result.steps[0].changed_after_refit == 0
    kept = {r.conditions: r.weights for r in result.policy.stored_rules()}
    for rule in policy.actions[1]:
        if rule.conditions != REDUNDANT:
            assert kept[rule.conditions] == pytest.approx((0.0, rule.weight), rel=1e-6)


@pytest.mark.parametrize("max_drop, validation_loss, rules_left", [(0.0, 0.0, 2), (0.0, 100.0, 3), (50.0, 100.0, 3),
                                                                   (100.0, 100.0, 2)])
def test_validation_episodes_step_back_to_the_last_policy_within_the_drop_there(monkeypatch, max_drop, validation_loss,
                                                                                 rules_left):
    """The search removes the rule that cannot fire (seed 0's episodes are real rollouts). On the
    validation episodes (seed 7) the written policy's score is faked: the original's real score
    there, minus ``validation_loss`` without the rule. The pruned policy is written only where
    that loses at most ``max_drop``, else the original's canonical form, with no steps."""
    import nsac_jax.running.prune as prune

    real = prune.policy_return
    original = real(_policy(), ENV, EPISODES, 7)

    def policy_return(policy, env_id, episodes, seed, exact=None):
        if seed != 7:
            return real(policy, env_id, episodes, seed, exact)
        return original - (0.0 if len(policy.stored_rules()) == 3 else validation_loss)

    monkeypatch.setattr(prune, "policy_return", policy_return)
    result = prune.prune_policy(_policy(), ENV, max_drop=max_drop, episodes=EPISODES, num_states=400,
                                validation_episodes=EPISODES, validation_seed=7)
    assert len(result.policy.stored_rules()) == rules_left
    assert len(result.steps) == 3 - rules_left
    assert result.validation_bound == original - max_drop
    assert result.validation_return == original - (validation_loss if rules_left == 2 else 0.0)
    assert result.validation_return >= result.validation_bound
    assert result.return_mean == real(result.policy, ENV, EPISODES, 0) >= result.bound


def _save(policy: RulePolicy, tmp_path) -> str:
    path = tmp_path / "p.json"
    policy.save(path)
    return str(path)


def test_prune_refuses_bad_arguments(tmp_path, capsys):
    path = _save(_policy(), tmp_path)
    for argv, word in ((["--policy", str(tmp_path / "none.json"), "--env", ENV], "cannot read"),
                       (["--policy", path, "--env", "Acrobot-v1"], "not for --env 'Acrobot-v1'"),
                       (["--policy", path, "--env", ENV, "--max-drop", "-1"], "--max-drop"),
                       (["--policy", path, "--env", ENV, "--max-drop", "nan"], "--max-drop"),
                       (["--policy", path, "--env", ENV, "--candidates", "0"], "--candidates")):
        assert cli.main(["prune", *argv, "--out", str(tmp_path / "o.json")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and word in err
    with pytest.raises(ValueError, match="max_drop: expected a finite number >= 0"):
        prune_policy(_policy(), ENV, max_drop=-0.5)
    blackjack = tmp_path / "blackjack.json"
    _blackjack_policy([]).save(blackjack)
    assert cli.main(["prune", "--policy", str(blackjack), "--env", "Blackjack-v1", "--validation-episodes", "10",
                     "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--validation-episodes" in err
    with pytest.raises(ValueError, match="^validation_episodes: "):
        prune_policy(_blackjack_policy([]), "Blackjack-v1", validation_episodes=10)
    with pytest.raises(ValueError, match="^validation_seed: the validation episodes must not be the pruning episodes"):
        prune_policy(_policy(), ENV, seed=3, validation_episodes=2, validation_seed=3)
    for argv, word in ((["--validation-seed", "5"], "--validation-seed: only with --validation-episodes"),
                       (["--validation-episodes", "4", "--seed", "3", "--validation-seed", "3"],
                        "--validation-seed: the validation episodes must not be the pruning episodes")):
        assert cli.main(["prune", "--policy", path, "--env", ENV, *argv, "--out", str(tmp_path / "o.json")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and word in err


def _blackjack_policy(extra: list[Rule]) -> RulePolicy:
    """Hit below 17 (player_sum <= 16), plus ``extra`` rules on the hit action."""
    import envs

    spec = envs.spec("Blackjack-v1")
    return RulePolicy("Blackjack-v1", spec.feature_names, spec.action_names,
                      [[], [Rule(2.0, (Condition(0, "<=", 16.5),)), *extra]])


def test_blackjack_exact_return_matches_the_dp_of_the_same_table_and_the_known_value():
    import envs
    from envs import blackjack
    from nsac_jax.running.runner import exact_policy_return

    policy = _blackjack_policy([])
    env, params = envs.make("Blackjack-v1")
    table = np.zeros(blackjack.POLICY_SHAPE)
    table[:17] = 1.0  # hit at player sums 0..16, whatever the dealer card and ace
    value = exact_policy_return(policy, "Blackjack-v1")
    assert value == pytest.approx(blackjack.policy_value(params, table), abs=1e-12)
    assert value == pytest.approx(-0.075852, abs=1e-6)  # REFERENCE.md: stick at >= 17
    assert evaluate_policy_file(policy, "Blackjack-v1", 4, 0)["exact_return"] == value
    assert "exact_return" not in evaluate_policy_file(_policy(), ENV, 2, 0)


def test_blackjack_prune_measures_exactly_and_removes_a_rule_that_changes_nothing():
    from nsac_jax.running.runner import exact_policy_return

    # a rule that can never fire (no player sum is >= 40) and one that changes real decisions
    # (hit soft hands up to 17: sums 17 with a usable ace)
    never = Rule(-5.0, (Condition(0, ">=", 40.0),))
    soft17 = Rule(3.0, (Condition(0, "<=", 17.5), Condition(2, ">=", 0.5)))
    policy = _blackjack_policy([never, soft17])
    result = prune_policy(policy, "Blackjack-v1", max_drop=0.0, num_states=400)
    assert result.evaluation == "exact"
    assert result.original_return == exact_policy_return(policy, "Blackjack-v1")
    assert result.return_mean == exact_policy_return(result.policy, "Blackjack-v1") >= result.bound
    assert never.conditions not in [r.conditions for r in result.policy.stored_rules()]
    assert result.policy.complexity()["parameters"] < policy.complexity()["parameters"]
    with pytest.raises(UsageError, match="has no exact return"):
        prune_policy(_policy(), ENV, exact=True)


@pytest.mark.slow
def test_blocks_remove_several_rules_per_measurement_and_still_meet_the_bound():
    from nsac_jax.running.runner import exact_policy_return

    nevers = [Rule(-1.0 - i, (Condition(0, ">=", 40.0 + i),)) for i in range(6)]  # no sum is >= 40
    policy = _blackjack_policy(nevers)
    one = prune_policy(policy, "Blackjack-v1", max_drop=0.0, num_states=400)
    blocks = prune_policy(policy, "Blackjack-v1", max_drop=0.0, num_states=400, max_block=8)
    assert all(len(step.removed) == 1 for step in one.steps)
    sizes = [len(step.removed) for step in blocks.steps]
    assert max(sizes) > 1 and len(blocks.steps) < len(one.steps), sizes  # fewer measurements
    assert sum(sizes) == len(policy.stored_rules()) - len(blocks.policy.stored_rules())
    for result in (one, blocks):
        kept = [r.conditions for r in result.policy.stored_rules()]
        assert not any(n.conditions in kept for n in nevers)
        assert result.return_mean == exact_policy_return(result.policy, "Blackjack-v1") >= result.bound
    with pytest.raises(ValueError, match="^max_block: "):
        prune_policy(policy, "Blackjack-v1", max_block=0)
