"""Seeds sharded over (forced) host devices and processes: sharded runs match per seed, seed
counts not divisible by the device count are padded, a two-process jax.distributed run merges.

Multi-device checks run in subprocesses with XLA_FLAGS=--xla_force_host_platform_device_count
(the flag must be set before JAX starts) and every one has a timeout."""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _env(devices: int, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NSAC_")}
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    env["JAX_PLATFORMS"] = "cpu"
    env.update(extra)
    return env


SHARDED_SCRIPT = textwrap.dedent("""
    import json, sys, jax, jax.numpy as jnp, numpy as np
    from nsac_jax.running import sharding
    from nsac_jax.learning.config import NSACConfig
    from nsac_jax.learning.nsac import make_trainer
    from nsac_jax.running.runner import seed_keys
    tr = make_trainer(NSACConfig(env="CartPole-v1", **json.loads(sys.argv[1])))
    plain = lambda x: np.asarray(jax.random.key_data(x)) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else np.asarray(x)
    reduces = {}
    def sharded(n, d):
        plan = sharding.plan_seeds(n, d, num_envs=tr.config.num_envs)
        keys = plan.put(seed_keys(0, n))
        state = plan.compile(tr.init, keys)(keys)
        # the chunk's first update unbatched (put_shared), as the runner gives it: search_every's branch
        run = plan.compile(lambda s, first: tr.run(s, 4, None, first), state, plan.put_shared(np.int32(0)), shared=1)
        out = plan.gather(run(state, plan.put_shared(np.int32(0))))
        reduces[n] = "all-reduce" in run.as_text()
        return plan, [plain(x) for x in jax.tree.leaves(out)]
    p5, five = sharded(5, 4)     # 5 seeds on 4 devices: padded to 8, 2 per device
    p4, four = sharded(4, 2)     # 4 seeds on 2 devices: 2 per device
    p1, one_env4 = sharded(1, 4)   # 1 seed: its 4 envs split over 4 devices
    p2, two_env2 = sharded(2, 4)   # 2 seeds x 2 devices each
    keys = seed_keys(0, 2)       # unsharded, one device, 2 seeds
    state = jax.jit(jax.vmap(tr.init))(keys)
    one = [plain(x) for x in jax.tree.leaves(jax.jit(jax.vmap(lambda s: tr.run(s, 4, None, 0)))(state))]
    same = all(np.array_equal(a[:4], b, equal_nan=True) for a, b in zip(five, four))
    def maxdiff(xs, ys, k=2):  # over the first k seeds
        return max(float(np.nanmax(np.abs(a[:k].astype(np.float64) - b[:k].astype(np.float64)))) for a, b in zip(xs, ys))
    print(json.dumps({"padded": p5.padded, "devices5": p5.num_devices, "per_device": p5.per_device,
                      "shapes5": sorted({x.shape[0] for x in five}), "same_equal_per_device": same,
                      "identical_leaves_vs_one_device": sum(np.array_equal(a[:2], b, equal_nan=True) for a, b in zip(five, one)),
                      "leaves": len(one),
                      "max_abs_diff_vs_one_device": maxdiff(five, one),
                      "meshes": [dict(p.mesh.shape) for p in (p1, p2, p5)],
                      "plan_only": [dict(sharding.plan_seeds(n, 4, num_envs=e).mesh.shape) for n, e in ((3, 4), (1, 6), (1, 5))],
                      "all_reduce": [reduces[n] for n in (1, 2, 5)],
                      "env_split_vs_one_device": [maxdiff(x, one, 1) for x in (one_env4, two_env2)],
                      "env_split_identical_leaves": [sum(np.array_equal(a[:1], b[:1], equal_nan=True) for a, b in zip(x, one))
                                                     for x in (one_env4, two_env2)]}))
""")


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_sharded_runs_match_per_seed_and_pad_nondivisible_counts(tiny):
    # 2 rules and search_every 2: updates 2 and 3 of the 4 take both branches of the search's lax.cond
    config = tiny(4, num_rules=2, search_every=2)
    proc = subprocess.run([sys.executable, "-c", SHARDED_SCRIPT, json.dumps(config)], cwd=ROOT, env=_env(4),
                          capture_output=True, text=True, timeout=220)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (r["padded"], r["devices5"], r["per_device"]) == (8, 4, 2)
    assert r["shapes5"] == [5]                      # padding copies dropped
    # equal per-device batch (2 seeds per device, 4 vs 2 devices): bit-identical, every leaf
    assert r["same_equal_per_device"]
    # vs one unsharded device: XLA's multi-device pipeline reassociates a few float ops;
    # on this tiny run only the float state drifts, at the float32 rounding level for the critic
    assert r["identical_leaves_vs_one_device"] >= r["leaves"] // 2
    assert r["max_abs_diff_vs_one_device"] < 5.0     # includes discrete threshold picks
    # fewer seeds than devices: each seed's envs are split over a group of devices, and the
    # update's sums over samples become all-reduces; without a split (5 seeds) there are none
    assert r["meshes"] == [{"seeds": 1, "envs": 4}, {"seeds": 2, "envs": 2}, {"seeds": 4, "envs": 1}]
    assert r["all_reduce"] == [True, True, False]
    # 3 seeds: 4 // 3 = 1 device each (3 used); 6 envs on 4 devices: 3 (the largest divisor);
    # 5 envs: 1 (prime, no even split)
    assert r["plan_only"] == [{"seeds": 3, "envs": 1}, {"seeds": 1, "envs": 3}, {"seeds": 1, "envs": 1}]
    # the split reorders float sums: the same float32-level drift as any multi-device run
    assert max(r["env_split_vs_one_device"]) < 5.0
    assert min(r["env_split_identical_leaves"]) >= r["leaves"] // 2


def test_plan_on_one_device_pads_and_rejects_too_many_devices():
    from nsac_jax.running import sharding
    from nsac_jax.util.errors import UsageError

    plan = sharding.plan_seeds(3, None)
    assert plan.num_devices == 1 and plan.padded == 3 and plan.local_seeds() == [0, 1, 2]
    tree = {"a": np.arange(3.0), "k": jax.random.split(jax.random.key(0), 3)}
    back = plan.gather(plan.put(tree))
    np.testing.assert_array_equal(back["a"], tree["a"])
    np.testing.assert_array_equal(jax.random.key_data(back["k"]), jax.random.key_data(tree["k"]))
    with pytest.raises(UsageError, match="--devices"):
        sharding.plan_seeds(3, len(jax.local_devices()) + 1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_two_process_distributed_run_completes_and_merges(tmp_path, tiny_flags):
    port, out = _free_port(), tmp_path / "run"
    cmd = [sys.executable, "-m", "nsac_jax", "train", "--env", "CartPole-v1", "--seeds", "3", *tiny_flags(2),
           "--eval-episodes", "2", "--out", str(out)]
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=_env(1, NSAC_COORDINATOR=f"127.0.0.1:{port}", NSAC_NUM_PROCESSES="2",
                                       NSAC_PROCESS_ID=str(i), NSAC_DISTRIBUTED_TIMEOUT="60"))
             for i in range(2)]
    try:
        errs = [p.communicate(timeout=220)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], "\n".join(e[-2000:] for e in errs)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == 3 and summary["processes"] == 2 and len(summary["devices"]) == 2
    assert len(summary["final_return_per_seed"]) == 3
    parts = [json.loads((out / f"summary_process{i}.json").read_text()) for i in range(2)]
    assert sorted(s for p in parts for s in p["local_seeds"]) == [0, 1, 2]   # 3 seeds padded to 4
    assert parts[0]["final_return_per_seed"] == summary["final_return_per_seed"]
    for i in range(3):
        assert (out / f"policy_seed{i}.json").exists()
    assert len((out / "curves.csv").read_text().splitlines()) == 1 + 3 * 2
