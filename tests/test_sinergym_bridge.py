"""The Sinergym bridge's protocol, batching, worker restarts and failure handling, with the
stand-in worker. Every test runs with its own temporary folder and must leave no worker
workspace (``nsac_sinergym_*``) in it."""

import json
import os
import shutil
import signal
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import host_env, sinergym_setup
from envs import sinergym_bridge as sb
from envs.registry import register


@pytest.fixture(autouse=True)
def own_temp_dir(tmp_path, monkeypatch):
    """A private temp dir and the default restart policy for each test; no workspace left."""
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    monkeypatch.setattr(host_env, "_POLICY", [host_env.RestartPolicy()])
    yield temp
    assert not [p.name for p in temp.glob("nsac_sinergym_*")], "a test left worker workspaces"


def _stand_in(*args, **kwargs):
    return sb.make("Stand-In-v0", python=sys.executable, extra_args=["--stand-in", *args],
                   **kwargs)


def _chunked(env, num_envs, steps, action=1):
    """``reset(key) -> state`` and ``chunk(state) -> (state, (obs, r, term, trunc, info))``
    with [steps, E] leaves, jitted, so a test can act on the workers between chunks."""

    def body(state, _):
        obs, state, r, term, trunc, info = jax.vmap(env.step)(
            jax.random.split(jax.random.key(0), num_envs), state,
            jnp.full(num_envs, action, jnp.int32))
        return state, (obs, r, term, trunc, info)

    reset = jax.jit(lambda key: jax.vmap(env.reset)(jax.random.split(key, num_envs))[1])
    chunk = jax.jit(lambda state: jax.lax.scan(body, state, None, length=steps))
    return reset, chunk


def _scan(env, num_envs, steps, action=1):
    def body(state, _):
        obs, state, r, term, trunc, info = jax.vmap(env.step)(
            jax.random.split(jax.random.key(0), num_envs), state,
            jnp.full(num_envs, action, jnp.int32))
        return state, (obs, r, term, trunc, info)

    @jax.jit
    def run(key):
        obs, state = jax.vmap(env.reset)(jax.random.split(key, num_envs))
        return obs, jax.lax.scan(body, state, None, length=steps)[1]

    return run


def test_protocol_batching_and_auto_reset():
    env, params = _stand_in("--episode-steps", "5")
    try:
        assert env.feature_names[0] == "x0" and len(env.feature_names) == 17
        assert env.num_actions == 10 and params.max_steps_in_episode == 4
        obs0, (obs, r, term, trunc, info) = _scan(env, 3, 9)(jax.random.key(1))
        assert len(env.pool.workers) == 3
        assert len(set(np.asarray(obs0[:, 1]).tolist())) == 3  # one seed per env
        np.testing.assert_array_equal(r, -1.0)
        # the episode ends on the last real transition (step episode_steps - 1) and restarts
        np.testing.assert_array_equal(trunc[:, 0], [0, 0, 0, 1, 0, 0, 0, 1, 0])
        assert not np.asarray(term).any()
        np.testing.assert_array_equal(obs[:, 0, 0], [1, 2, 3, 0, 1, 2, 3, 0, 1])
        np.testing.assert_array_equal(info["final_observation"][:, 0, 0],
                                      [1, 2, 3, 4, 1, 2, 3, 4, 1])
        np.testing.assert_allclose(info["energy_term"] + info["comfort_term"], r)
        # unbatched use goes through worker 0
        obs, state = jax.jit(env.reset)(jax.random.key(5))
        obs, state, r, *_ = jax.jit(env.step)(jax.random.key(0), state, 3)
        assert float(obs[0]) == 1.0 and float(r) == -3.0
    finally:
        env.close()
    assert not env.pool.workers


def test_killed_worker_is_restarted_and_the_run_finishes(capfd):
    env, _ = _stand_in("--episode-steps", "50")
    reset, chunk = _chunked(env, 2, 3)
    state, _ = chunk(reset(jax.random.key(0)))
    killed = env.pool.workers[1]
    os.kill(killed.proc.pid, signal.SIGKILL)        # mid-episode, between two chunks
    state, (obs, r, _, trunc, info) = chunk(state)
    state, (obs2, *_) = chunk(state)
    np.testing.assert_array_equal(state.restarts, [0, 1])
    assert host_env.restart_counts(jax.tree.map(lambda x: x[None], state)).tolist() == [1]
    # the interrupted episode ends truncated, reward 0, at the observation it was stepped from
    np.testing.assert_array_equal(trunc[:, 1], [1, 0, 0])
    np.testing.assert_array_equal(trunc[:, 0], [0, 0, 0])
    assert float(r[0, 1]) == 0.0 and float(info["final_observation"][0, 1, 0]) == 3.0
    np.testing.assert_array_equal(obs[:, 1, 0], [0, 1, 2])        # a new episode in slot 1
    np.testing.assert_array_equal(obs2[:, :, 0], [[7, 3], [8, 4], [9, 5]])
    err = capfd.readouterr().err
    assert "worker 1 of env 'Stand-In-v0'" in err and "exit code -9" in err
    assert "restarted it" in err and "Traceback" not in err
    assert not killed.folder.exists() and not killed.log_path.exists()   # evidence reported
    assert env.pool.workers[1].folder.name == "worker1_restart1"
    root = env.pool.root
    env.close()
    assert not root.exists()


def test_hanging_worker_is_killed_and_restarted(tmp_path):
    env, _ = _stand_in("--hang-after", "2", "--fault-marker", str(tmp_path / "hung"),
                       step_timeout_s=1.0)
    reset, chunk = _chunked(env, 2, 6)
    state = reset(jax.random.key(0))
    procs = [w.proc for w in env.pool.workers]
    start = time.monotonic()
    state, (obs, _, _, trunc, _) = chunk(state)
    assert time.monotonic() - start < 20
    assert int(state.restarts.sum()) == 1   # whichever worker took the marker hung, once
    assert procs[int(np.argmax(state.restarts))].poll() is not None
    assert int(trunc.sum()) == 1 and np.all(np.isfinite(obs))
    env.close()


def test_crashing_worker_past_the_restart_limit_is_one_clear_error(capfd):
    env, _ = _stand_in("--crash-after", "3")   # every worker, restarted or not, crashes
    procs = [w.proc for w in env.pool.workers]
    start = time.monotonic()
    with pytest.raises(Exception, match=r"Stand-In-v0.*workspace.*kept.*died during step "
                                        r"\(exit code 3\); gave up: restart limit reached"):
        jax.block_until_ready(_scan(env, 2, 10)(jax.random.key(0)))
    assert time.monotonic() - start < 30
    assert all(p.poll() is not None for p in procs + [w.proc for w in env.pool.workers])
    err = capfd.readouterr().err
    assert err.count("restarted it") == 3 and "Traceback" not in err
    assert "jax.io_callback failed" not in err
    # only the failed worker's workspace and log are kept, and the message says where
    kept = sorted(p.name for p in env.pool.root.iterdir())
    assert len(kept) == 2 and kept[0].startswith("worker") and kept[1] == kept[0] + ".log"
    with pytest.raises(sb.SinergymWorkerError, match="shut down"):
        env.pool.step(np.zeros(2, int))
    env.close()
    shutil.rmtree(env.pool.root)


def test_hanging_worker_without_restarts_times_out():
    env, _ = _stand_in("--hang-after", "2", step_timeout_s=2.0,
                       restart_policy=host_env.RestartPolicy(max_restarts=0))
    start = time.monotonic()
    with pytest.raises(Exception, match="did not answer step within the timeout"):
        jax.block_until_ready(_scan(env, 2, 10)(jax.random.key(0)))
    assert time.monotonic() - start < 30
    assert all(w.proc.poll() is not None for w in env.pool.workers)
    env.close()
    shutil.rmtree(env.pool.root)


def test_restart_policy_is_validated_and_windowed():
    with pytest.raises(ValueError, match=r"max_restarts: expected an integer >= 0, got -1"):
        host_env.RestartPolicy(max_restarts=-1)
    with pytest.raises(ValueError, match=r"window_s: expected a finite number of seconds > 0"):
        host_env.configure(window_s=0)
    policy = host_env.RestartPolicy(max_restarts=2, window_s=10.0)
    assert policy.allows((0.0,), 5.0) and not policy.allows((0.0, 4.0), 5.0)
    assert policy.allows((0.0, 4.0), 12.0)        # the first restart has left the window


def test_known_fault_is_recognised_inside_a_jax_error(monkeypatch, capsys):
    fault = host_env.record(sb.SinergymWorkerError("sinergym: worker 0 died, log L"))
    wrapped = jax.errors.JaxRuntimeError(f"INTERNAL: CpuCallback error ... {fault}")
    assert host_env.as_fault(wrapped) is fault
    assert host_env.as_fault(RuntimeError(str(fault))) is None
    assert host_env.as_fault(jax.errors.JaxRuntimeError("other")) is None
    assert capsys.readouterr().err == ""
    monkeypatch.setenv("NSAC_DEBUG", "1")
    assert host_env.as_fault(wrapped) is fault
    assert "JaxRuntimeError" in capsys.readouterr().err


def test_keep_workspaces_keeps_them_and_says_where(capfd):
    host_env.configure(keep_workspaces=True)
    env, _ = _stand_in()
    root = env.pool.root
    env.close()
    assert (root / "worker0.log").exists()
    assert f"kept in {root}" in capfd.readouterr().err
    shutil.rmtree(root)


def test_worker_failing_at_start_names_the_env(tmp_path):
    # without --stand-in the worker imports sinergym, which this interpreter lacks
    with pytest.raises(sb.SinergymWorkerError,
                       match=r"Eplus-nothing-v1.*workspace.*failed in start: .*Error"):
        sb.make("Eplus-nothing-v1", python=sys.executable, root=tmp_path)


def test_missing_worker_env_says_how_to_set_up(tmp_path, monkeypatch):
    monkeypatch.setenv("NSAC_SINERGYM_VENV", str(tmp_path / "none"))
    with pytest.raises(sinergym_setup.SinergymSetupError, match="nsac sinergym setup"):
        envs.make("sinergym:Eplus-never-made-in-this-process-v1")   # a made id would be cached


def test_setup_rejects_old_python(tmp_path):
    old = "/usr/bin/python3" if sinergym_setup.python_version("/usr/bin/python3") else None
    if old is None or sinergym_setup.python_version(old) >= (3, 12):
        pytest.skip("no Python < 3.12 at /usr/bin/python3 to try")
    with pytest.raises(sinergym_setup.SinergymSetupError, match="needs Python >= 3.12"):
        sinergym_setup.setup_worker_env(old, venv=tmp_path / "v")
    with pytest.raises(sinergym_setup.SinergymSetupError, match="does not run"):
        sinergym_setup.setup_worker_env(str(tmp_path / "nope"), venv=tmp_path / "v")


@pytest.mark.slow  # end-to-end: the group .ci/run runs with -m slow
def test_training_on_a_bridge_env_runs_seeds_one_after_another(tmp_path):
    """``nsac train`` on a ``sinergym:`` env (here the stand-in worker, registered under a
    ``sinergym:`` id): a SequentialPlan, seeds one after another, a policy per seed."""
    from nsac_jax.learning.config import NSACConfig
    from nsac_jax.running import sharding
    from nsac_jax.running.runner import evaluate_states, run_training

    env, params = _stand_in("--episode-steps", "12")
    try:
        register("sinergym:Stand-In-v0", lambda: (env, params), env.feature_names, env.action_names)
        config = NSACConfig(env="sinergym:Stand-In-v0", num_envs=2, rollout_steps=8, total_steps=2 * 8 * 3,
                            num_rules=2, max_conditions=2)
        outcome = run_training(config, 2, 0, log=lambda m: None)
        assert isinstance(outcome.plan, sharding.SequentialPlan)
        assert outcome.metrics["return_mean"].shape == (2, 3)
        assert np.all(np.isfinite(outcome.metrics["return_mean"][:, -1]))   # 24 steps: 2 episodes per env
        assert outcome.state.ensemble.weights.shape == (2, 10, 2)
        returns = evaluate_states(outcome.trainer, outcome.state, 0, 1)   # seeds in turn too
        assert returns.shape == (2, 1) and np.all(returns < 0)               # stand-in reward: -action
    finally:
        env.close()


@pytest.mark.slow
def test_init_policy_fine_tuning_on_a_bridge_env_end_to_end(tmp_path):
    """``nsac train --init-policy`` on a ``sinergym:`` env (the stand-in worker): the run starts
    from the file's rules, trains, evaluates greedily and stochastically and writes its policy."""
    from nsac_jax.cli.main import main

    env, params = _stand_in("--episode-steps", "12")
    try:
        register("sinergym:Stand-In-v0", lambda: (env, params), env.feature_names, env.action_names)
        start = {"format": "nsac-policy/1", "env": "sinergym:Stand-In-v0", "feature_names": list(env.feature_names),
                 "action_names": list(env.action_names),
                 "actions": [{"name": n, "rules": [{"weight": 3.0, "conditions": []}] if i == 2 else []}
                             for i, n in enumerate(env.action_names)]}
        (tmp_path / "start.json").write_text(json.dumps(start))
        out = tmp_path / "run"
        assert main(["train", "--env", "sinergym:Stand-In-v0", "--init-policy", str(tmp_path / "start.json"),
                     "--num-envs", "2", "--rollout-steps", "8", "--total-steps", "32", "--rules", "2",
                     "--max-conditions", "2", "--eval-episodes", "1", "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["total_env_steps"] == 32 and len(summary["final_return_stochastic_per_seed"]) == 1
        assert json.loads((out / "config.json").read_text())["init_policy"] == str(tmp_path / "start.json")
        policy = json.loads((out / "policy_seed0.json").read_text())
        assert policy["env"] == "sinergym:Stand-In-v0"
    finally:
        env.close()


@pytest.mark.slow  # ~11 s, end-to-end: the group .ci/run runs with -m slow
def test_training_restarts_a_killed_worker_and_counts_it_for_its_seed(tmp_path):
    from nsac_jax.learning.config import NSACConfig
    from nsac_jax.running.runner import run_training

    env, params = _stand_in("--episode-steps", "12", "--crash-after", "5",
                            "--fault-marker", str(tmp_path / "crashed"))
    try:
        register("sinergym:Stand-In-v0", lambda: (env, params), env.feature_names, env.action_names)
        config = NSACConfig(env="sinergym:Stand-In-v0", num_envs=2, rollout_steps=8, total_steps=2 * 8 * 3,
                            num_rules=2, max_conditions=2)
        lines = []
        outcome = run_training(config, 2, 0, log=lines.append)
        assert host_env.restart_counts(outcome.state).tolist() == [1, 0]   # seed 0 runs first
        assert lines[-1].endswith("restarts 1")
        assert outcome.metrics["return_mean"].shape == (2, 3)
    finally:
        env.close()


@pytest.mark.slow  # end-to-end: the group .ci/run runs with -m slow
def test_cli_stops_past_the_restart_limit_with_a_checkpoint_and_resumes(tmp_path, capfd):
    from nsac_jax.cli import main

    current = {}

    def use(*args):
        current["env"] = _stand_in(*args)
        register("sinergym:Stand-In-v0", lambda: current["env"], *(
            getattr(current["env"][0], n) for n in ("feature_names", "action_names")))

    out = tmp_path / "run"
    use("--crash-after", "10")     # every worker crashes on its 10th step: update 3 of 6
    try:
        with pytest.raises(SystemExit) as stopped:
            main(["train", "--env", "sinergym:Stand-In-v0", "--num-envs", "2", "--rollout-steps", "4",
                  "--total-steps", "48", "--rules", "2", "--max-conditions", "2", "--checkpoint-every", "2",
                  "--eval-episodes", "1", "--max-restarts", "1", "--out", str(out)])
        err = capfd.readouterr().err
        assert stopped.value.code == host_env.EXIT_STATUS == 75
        last = err.strip().splitlines()[-1]
        assert last.startswith("nsac train: sinergym: worker ") and "exit code 3" in last
        assert "log " in last and "kept" in last
        assert last.endswith(f"checkpoint of update 2 saved; resume with: nsac train --resume {out}")
        assert "Traceback" not in err and err.count("restarted it") == 1
        assert (out / "checkpoints" / "ckpt_00000002.json").exists()
        failed_root = current["env"][0].pool.root
        current["env"][0].close()
        shutil.rmtree(failed_root)

        use()                       # a healthy worker: the resumed run completes
        assert main(["train", "--resume", str(out), "--max-restarts", "1"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["total_env_steps"] == 48 and summary["worker_restarts_per_seed"] == [0]
        assert "resumed from checkpoint at update 2" in capfd.readouterr().err
        current["env"][0].close()

        use("--crash-after", "2")   # evaluation past the limit: the same one line, status 75
        code = main(["eval", "--policy", str(out / "policy_seed0.json"), "--env", "sinergym:Stand-In-v0",
                     "--episodes", "1", "--max-restarts", "0"])
        err = capfd.readouterr().err
        assert code == 75 and err.startswith("nsac eval: sinergym: worker ") and err.count("\n") == 1
        failed_root = current["env"][0].pool.root
        current["env"][0].close()
        shutil.rmtree(failed_root)
    finally:
        current["env"][0].close()
