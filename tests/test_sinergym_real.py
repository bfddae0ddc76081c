"""Real Sinergym/EnergyPlus through the bridge, a few hundred steps (installs the worker env)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import hvac, sinergym_setup

pytestmark = pytest.mark.slow  # installs and runs real EnergyPlus

ENV_ID = "Eplus-5zone-hot-discrete-v1"


@pytest.fixture(scope="module")
def real_env():
    try:
        sinergym_setup.find_python()
    except sinergym_setup.SinergymSetupError as err:
        pytest.skip(f"no Python >= 3.12 for the Sinergym worker: {err}")
    sinergym_setup.setup_worker_env()  # idempotent; about 80 s the first time
    env, params = envs.make(f"sinergym:{ENV_ID}")
    yield env, params
    env.close()


def test_real_sinergym_through_the_bridge(real_env):
    env, params = real_env
    spec = envs.spec(f"sinergym:{ENV_ID}")
    assert spec.feature_names == hvac.feature_names(1)
    assert spec.action_names == hvac.ACTION_NAMES
    assert params.max_steps_in_episode == 35039
    num_envs, steps = 2, 300
    actions = jax.random.randint(jax.random.key(0), (steps, num_envs), 0, 10)

    @jax.jit
    def run(key):
        obs, state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def body(state, a):
            obs, state, r, term, trunc, info = jax.vmap(env.step)(
                jax.random.split(key, num_envs), state, a)
            return state, (obs, r, term, trunc, info)

        return obs, jax.lax.scan(body, state, actions)[1]

    obs0, (obs, r, term, trunc, info) = jax.block_until_ready(run(jax.random.key(1)))
    names = spec.feature_names
    assert obs.shape == (steps, num_envs, 17)
    assert not np.asarray(term).any() and not np.asarray(trunc).any()
    np.testing.assert_allclose(obs[:, :, names.index("heating_setpoint")],
                               np.asarray(hvac.HEATING_SETPOINTS)[np.asarray(actions)])
    np.testing.assert_allclose(r, info["energy_term"] + info["comfort_term"], rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_allclose(info["energy_term"],
                               -0.5e-4 * obs[:, :, names.index("HVAC_electricity_demand_rate")],
                               rtol=1e-4)
    # same weather in both workers; zone temperatures differ with the actions
    np.testing.assert_allclose(obs[:, 0, 3], obs[:, 1, 3])
    assert 10 < float(obs[:, :, 9].mean()) < 30
    np.testing.assert_array_equal(obs[-1, 0, :3], [1, 4, 3])  # 300 steps: 4 Jan, 03:00


def test_real_worker_killed_once_is_restarted_and_the_run_finishes(real_env):
    """SIGKILL one EnergyPlus worker between two compiled chunks: its slot gets a new worker and
    a new episode (the old one truncated), the restart is counted, and the run goes on."""
    import os
    import signal

    env, _ = real_env
    num_envs, steps = 2, 40

    def body(state, a):
        obs, state, r, _, trunc, _ = jax.vmap(env.step)(
            jax.random.split(jax.random.key(0), num_envs), state, a)
        return state, (obs, r, trunc)

    reset = jax.jit(lambda key: jax.vmap(env.reset)(jax.random.split(key, num_envs))[1])
    chunk = jax.jit(lambda state: jax.lax.scan(body, state, jnp.full((steps, num_envs), 4, jnp.int32)))
    state, _ = chunk(reset(jax.random.key(2)))
    killed = env.pool.workers[0]
    os.kill(killed.proc.pid, signal.SIGKILL)
    state, (obs, r, trunc) = chunk(state)
    state, (obs2, _, trunc2) = chunk(state)
    np.testing.assert_array_equal(state.restarts, [1, 0])
    assert killed.proc.poll() is not None and env.pool.workers[0].proc.poll() is None
    np.testing.assert_array_equal(np.asarray(trunc)[:, 0], [1] + [0] * (steps - 1))
    assert not np.asarray(trunc2).any() and np.all(np.isfinite(obs2))
    # slot 0 starts again on 1 Jan 00:00 with a zero-reward truncated step; slot 1 goes on
    np.testing.assert_array_equal(obs[0, :, :3], [[1, 1, 0], [1, 1, steps // 4]])
    assert float(r[0, 0]) == 0.0


def test_nsac_train_runs_in_real_energyplus(real_env, tmp_path):
    """``nsac train`` in real EnergyPlus end to end: two workers, four updates, the contract's files."""
    import csv
    import json

    from nsac_jax import cli
    from nsac_jax.policies.policy import RulePolicy

    out = tmp_path / "run"
    assert cli.main(["train", "--env", f"sinergym:{ENV_ID}", "--seeds", "1", "--num-envs", "2", "--rollout-steps", "64",
                     "--total-steps", "512", "--rules", "2", "--eval-episodes", "0", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == f"sinergym:{ENV_ID}" and summary["total_env_steps"] == 512
    rows = list(csv.DictReader((out / "curves.csv").read_text().splitlines()))
    assert [int(r["env_steps"]) for r in rows] == [128, 256, 384, 512]
    assert all(0 <= float(r["entropy"]) <= np.log(10) + 1e-5 for r in rows) and int(rows[-1]["rules"]) >= 1
    policy = RulePolicy.load(out / "policy_seed0.json")
    assert policy.env == f"sinergym:{ENV_ID}" and policy.feature_names == hvac.feature_names(1)
