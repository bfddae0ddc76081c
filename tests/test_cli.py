"""`nsac` end to end: the contract's output files, and bad input -> exit 2 with one line."""

import csv
import json
import subprocess
import sys

import jax
import numpy as np
import pytest

from nsac_jax.cli import main
from nsac_jax.learning.config import NSACConfig


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "nsac_jax", *args], capture_output=True, text=True, timeout=timeout)


def test_train_writes_every_contract_file(tmp_path, tiny_flags):
    out = tmp_path / "run"
    result = run_cli("train", "--env", "CartPole-v1", "--seeds", "2", *tiny_flags(total_steps=2048, rollout_steps=32), "--eval-episodes", "3", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "update" in result.stderr and "steps/s" in result.stderr  # progress lines
    summary = json.loads((out / "summary.json").read_text())
    for key in ("env", "algo", "seeds", "total_env_steps", "compile_seconds", "train_seconds", "env_steps_per_second",
                "final_return_mean", "final_return_std", "final_return_per_seed", "complexity", "jax_version", "devices"):
        assert key in summary, key
    assert summary["algo"] == "nsac" and summary["seeds"] == 2 and len(summary["final_return_per_seed"]) == 2
    per_seed = summary["final_return_stochastic_per_seed"]   # the sampled policy's evaluation too
    assert len(per_seed) == 2 and all(r >= 8 for r in per_seed)   # CartPole: at least 8 steps per episode
    assert summary["final_return_stochastic_mean"] == pytest.approx(np.mean(per_seed))
    assert summary["final_return_stochastic_std"] == pytest.approx(np.std(per_seed))
    assert set(summary["complexity"]) >= {"rules", "conditions", "parameters"}
    rows = list(csv.DictReader((out / "curves.csv").read_text().splitlines()))
    assert list(rows[0])[:4] == ["seed", "update", "env_steps", "return_mean"] and len(rows) == 2 * (2048 // 128)
    for row in rows:  # the per-update diagnostics of NSAC (contract: entropy, kl, rules_changed, ...)
        assert 0 <= float(row["entropy"]) <= np.log(2) + 1e-6 and float(row["kl"]) >= -1e-6
        assert row["replacement_accepted"] in ("0", "1") and 0 <= int(row["rules_changed"]) <= 2 * 3
        assert int(row["rules"]) <= 2 * 3 and float(row["value_loss"]) >= 0
    first = [r for r in rows if r["seed"] == "0"][0]
    assert first["rules"] == "2" and first["rules_changed"] == "2"   # the first update adds one rule per action
    assert (out / "curves.png").stat().st_size > 1000
    config = json.loads((out / "config.json").read_text())
    assert config["num_rules"] == 3 and config["env"] == "CartPole-v1"
    for i in range(2):
        policy = json.loads((out / f"policy_seed{i}.json").read_text())
        assert policy["format"] == "nsac-policy/1" and policy["env"] == "CartPole-v1"


def test_eval_zero_episodes_gives_null_returns(tmp_path, tiny_flags):
    out = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", "--seeds", "2", *tiny_flags(total_steps=2048, rollout_steps=32), "--eval-episodes", "0", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["final_return_mean"] is None and summary["final_return_per_seed"] is None


@pytest.mark.parametrize("args, needle", [
    (["train", "--rules", "0"], "--rules"),
    (["train", "--seeds", "-1"], "--seeds"),
    (["train", "--env", "MountainCar-v0", "--max-conditions", "99"], "max_conditions"),
    (["train", "--env", "NoSuchEnv-v9"], "NoSuchEnv-v9"),
    (["train", "--algo", "sarsa"], "sarsa"),
    (["train", "--total-steps", "ten"], "--total-steps"),
    (["rules", "--policy", "/nonexistent/policy.json"], "policy"),
    # seeds past 32 bits would alias smaller ones (2**32 + 5 runs seed 5's stream) or overflow in jax
    (["train", "--seed", str(2**32)], "--seed"),
    (["train", "--seed", str(2**64)], "--seed"),
    (["eval", "--policy", "p.json", "--env", "CartPole-v1", "--seed", str(2**32 + 5)], "--seed"),
    (["prune", "--policy", "p.json", "--env", "CartPole-v1", "--out", "q.json", "--validation-episodes", "5",
      "--validation-seed", str(2**32)], "--validation-seed"),
    (["imitate", "--env", "HVAC-1Zone-v0", "--controller", "rbc", "--out", "q.json", "--seed", "-1"], "--seed"),
])
def test_bad_input_exits_2_with_one_line(args, needle, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err


def test_bad_input_from_the_console_entry_point_has_no_traceback():
    result = run_cli("train", "--env", "MountainCar-v0", "--max-conditions", "99")
    assert result.returncode == 2 and "max_conditions" in result.stderr and "Traceback" not in result.stderr


def test_bad_config_file(tmp_path, capsys):
    bad_key = tmp_path / "a.toml"
    bad_key.write_text("num_rulez = 3\n")
    bad_type = tmp_path / "b.toml"
    bad_type.write_text('num_rules = "many"\n')
    not_toml = tmp_path / "c.toml"
    not_toml.write_text("num_rules = [\n")
    cases = ((bad_key, "num_rulez"), (bad_type, "num_rules"), (not_toml, "is not valid TOML"),
             (tmp_path / "missing.toml", "cannot read"))
    for path, needle in cases:
        assert main(["train", "--config", str(path), "--out", str(tmp_path / "x")]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], lines


def test_bad_config_file_on_resume(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({**NSACConfig(env="CartPole-v1").to_dict(), "algo": "nsac"}))
    not_toml = tmp_path / "c.toml"
    not_toml.write_text("num_rules = [\n")
    assert main(["train", "--resume", str(run), "--config", str(not_toml)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--config" in lines[0] and "is not valid TOML" in lines[0], lines


def test_resume_compares_fields_left_out_of_config_json_at_their_default(tmp_path):
    """PPO's ``init_seed`` is left out of ``config.json`` at -1: a ``--config`` that sets it to -1
    is the same config, one that sets it to 3 is refused with the field named."""
    import argparse

    from nsac_jax.baselines.ppo import PPOConfig
    from nsac_jax.cli.train import _resume_settings
    from nsac_jax.util.errors import UsageError

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({**PPOConfig().to_dict(), "algo": "ppo"}))
    for value, refused in ((-1, False), (3, True)):
        toml = tmp_path / f"c{value}.toml"
        toml.write_text(f"init_seed = {value}\n")
        args = argparse.Namespace(resume=str(run), config=str(toml), explicit_flags=[], out="runs/latest")
        if refused:
            with pytest.raises(UsageError, match="different config: init_seed"):
                _resume_settings(args)
        else:
            assert _resume_settings(args)[0] == PPOConfig()


def test_help_lists_flags_with_defaults():
    result = run_cli("train", "--help")
    assert result.returncode == 0
    for flag in ("--env", "--algo", "--seeds", "--total-steps", "--rules", "--max-conditions", "--num-envs", "--rollout-steps",
                 "--warm-start-steps", "--config", "--eval-episodes", "--checkpoint-every", "--resume", "--devices", "--seed", "--out"):
        assert flag in result.stdout, flag
    assert "default" in result.stdout


def test_seeds_outside_32_bits_are_refused_where_they_would_alias():
    from nsac_jax.running.runner import seed_keys
    from nsac_jax.util.seeds import MAX_SEED, check_seed

    assert check_seed(MAX_SEED) == MAX_SEED and check_seed(np.int64(7)) == 7
    for bad in (-1, MAX_SEED + 1, 2**32 + 5, 2**64, True, 1.0, "3"):
        with pytest.raises(ValueError, match="base_seed: expected an integer in"):
            seed_keys(bad, 2)
    # the largest seed is a stream of its own, not seed 0's or 1's
    assert not np.array_equal(jax.random.key_data(seed_keys(MAX_SEED, 1)), jax.random.key_data(seed_keys(0, 1)))


def test_rule_policy_evaluation_compiles_once_per_env_and_shape_and_matches_a_fresh_rollout():
    import envs
    from nsac_jax.core.rule_text import Condition, Rule
    from nsac_jax.core.rules import greedy_actions
    from nsac_jax.learning.evaluate import episode_limit, evaluate
    from nsac_jax.policies.policy import RulePolicy
    from nsac_jax.running.runner import _cached_greedy_returns, evaluate_policy_file

    spec = envs.spec("CartPole-v1")
    env, params = envs.make("CartPole-v1")
    sizes = []
    for seed in range(3):  # three policies of one shape (2 actions x 2 rules x 1 condition), other rules and weights
        rng = np.random.default_rng(seed)
        policy = RulePolicy("CartPole-v1", spec.feature_names, spec.action_names, [
            [Rule(float(rng.normal()), (Condition(int(rng.integers(4)), "<=", float(rng.normal(scale=0.1))),))
             for _ in range(2)] for _ in range(2)])
        got = evaluate_policy_file(policy, "CartPole-v1", 7, seed)["return_mean"]
        fresh = evaluate(jax.random.key(seed), env, params,
                         lambda obs, mask, e=policy.ensemble: greedy_actions(e, obs, mask), 7, episode_limit(params))
        assert got == float(np.mean(np.asarray(fresh, np.float64)))
        sizes.append(_cached_greedy_returns._cache_size())
    assert sizes[0] == sizes[1] == sizes[2]  # the first compiled (or found) it; the others reused it


def test_eval_runs_a_policy_on_an_env_with_the_same_interface_and_refuses_others():
    import envs
    from envs import hvac
    from nsac_jax.core.rules import empty_ensemble
    from nsac_jax.policies.policy import RulePolicy
    from nsac_jax.running.runner import evaluate_policy_file
    from nsac_jax.util.errors import UsageError

    # a policy trained on the 1-zone surrogate, run on another env with its observation and action
    # names (as real Sinergym's Eplus-5zone-hot-discrete-v1 has): a transfer, reported as such
    policy = RulePolicy.from_ensemble(empty_ensemble(10, 2, 2), envs.spec("HVAC-1Zone-v0"))
    envs.register("HVAC-1Zone-1day-test", lambda: (hvac.HVACEnv(1), hvac.HVACEnv(1).default_params.replace(
        max_steps_in_episode=hvac.STEPS_PER_DAY)), hvac.feature_names(1), hvac.ACTION_NAMES)
    result = evaluate_policy_file(policy, "HVAC-1Zone-1day-test", 1, 0)
    assert result["policy_env"] == "HVAC-1Zone-v0" and result["env"] == "HVAC-1Zone-1day-test"
    assert np.isfinite(result["return_mean"]) and result["return_mean"] < 0
    assert "policy_env" not in evaluate_policy_file(
        RulePolicy.from_ensemble(empty_ensemble(2, 2, 2), envs.spec("CartPole-v1")), "CartPole-v1", 2, 0)
    cartpole = RulePolicy.from_ensemble(empty_ensemble(2, 2, 2), envs.spec("CartPole-v1"))
    with pytest.raises(UsageError, match="different observation or action names"):
        evaluate_policy_file(cartpole, "Acrobot-v1", 1, 0)


@pytest.mark.slow
def test_rule_basis_flag_sets_the_field_and_trains_a_shared_basis(tmp_path, tiny_flags):
    out = tmp_path / "run"
    assert main(["train", "--env", "CartPole-v1", *tiny_flags(total_steps=1024, rollout_steps=32), "--rule-basis", "shared",
                 "--eval-episodes", "0", "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["rule_basis"] == "shared"
    from nsac_jax.policies.policy import RulePolicy

    # one rule set weighing both actions: at most --rules (3) rules, each with a weight per action,
    # stored in the multi-action format (a per-action basis has up to 3 rules per action)
    doc = json.loads((out / "policy_seed0.json").read_text())
    assert doc["format"] == "nsac-policy/2" and 1 <= len(doc["rules"]) <= 3
    assert all(set(rule["weights"]) == {"push_left", "push_right"} for rule in doc["rules"])
    assert len(RulePolicy.load(out / "policy_seed0.json").stored_rules()) == len(doc["rules"])
