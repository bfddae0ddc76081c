"""Hyperparameter sweeps (nsac_jax/sweep.py, benchmarks/sweep.py): every grid point of one compiled
batch trains what a separate ``run_training`` of that config trains, rows come out in grid order,
and bad grids are refused with the field named."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsac_jax.learning.config import NSACConfig
from nsac_jax.learning.nsac import make_trainer
from nsac_jax.running.runner import run_training, seed_keys
from nsac_jax.running.sweep import grid_points, run_sweep, with_hyper
from nsac_jax.util.errors import UsageError


def test_grid_points_are_the_cartesian_product_in_key_order():
    points = grid_points({"kl_coef": [1.0, 5.0], "gamma": [0.9, 0.99, 0.999]})
    assert len(points) == 6
    assert points[0] == {"kl_coef": 1.0, "gamma": 0.9} and points[-1] == {"kl_coef": 5.0, "gamma": 0.999}
    assert points[1] == {"kl_coef": 1.0, "gamma": 0.99}


@pytest.mark.parametrize("grid, match", [
    ({"num_rules": [3, 4]}, "num_rules.*cannot vary"),
    ({"gamma": []}, "gamma expected a non-empty list"),
    ({"gamma": 0.9}, "gamma expected a non-empty list"),
    ({"gamma": [0.9, 1.5]}, r"grid point \{'gamma': 1.5\}.*gamma"),
])
def test_bad_grids_are_refused_naming_the_field(grid, match, tiny):
    with pytest.raises(UsageError, match=match):
        run_sweep(NSACConfig(env="CartPole-v1", **tiny(6)), grid, 1, eval_episodes=0, log=lambda m: None)


@pytest.mark.slow  # end-to-end: the group .ci/run runs with -m slow
def test_traced_hyperparameters_compute_what_the_static_config_computes(tiny):
    point = {"gamma": 0.95, "kl_coef": 2.0, "entropy_coef": 0.02, "critic_lr": 1e-3, "actor_reg": 0.01}
    # CartPole's preset KL bound off: its accept/backtrack decisions compare a KL with a threshold,
    # so the two programs' float differences (1e-6) could flip one, and that is not what is tested
    static = make_trainer(NSACConfig(env="CartPole-v1", **tiny(6, max_kl=0.0), **point))
    traced = make_trainer(NSACConfig(env="CartPole-v1", **tiny(6, max_kl=0.0)))
    keys = seed_keys(0, 2)
    hyper = {k: jnp.full(2, v, jnp.float32) for k, v in point.items()}

    def run_static(key):
        return static.run(static.init(key), 3)

    def run_traced(key, h):
        t = with_hyper(traced, h)
        return t.run(t.init(key), 3)

    a = jax.jit(jax.vmap(run_static))(keys)
    b = jax.jit(jax.vmap(run_traced))(keys, hyper)
    ea, eb = a[0].ensemble, b[0].ensemble
    np.testing.assert_array_equal(np.asarray(ea.features), np.asarray(eb.features))
    np.testing.assert_allclose(np.asarray(ea.weights), np.asarray(eb.weights), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(a[1]["return_mean"]), np.asarray(b[1]["return_mean"]), equal_nan=True)


@pytest.mark.slow  # end-to-end: the group .ci/run runs with -m slow
def test_sweep_script_rows_and_curves_match_separate_runs_of_each_point(tmp_path, capsys, tiny):
    from benchmarks import sweep as script
    grid = tmp_path / "grid.toml"
    grid.write_text(
        'env = "CartPole-v1"\nseeds = 2\nseed = 3\neval_episodes = 2\n'
        "[config]\nnum_envs = 4\nrollout_steps = 16\ntotal_steps = 384\nnum_rules = 3\nmax_conditions = 2\n"
        "max_kl = 0.0\n"   # CartPole's preset KL bound off: with it kl_coef 0.5 and 5 act alike at first
        "[grid]\nkl_coef = [0.5, 5.0]\nentropy_coef = [0.05]\n"
    )
    out = tmp_path / "out"
    assert script.main(["--grid", str(grid), "--out", str(out)]) == 0
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(float(r["kl_coef"]), float(r["entropy_coef"])) for r in rows] == [(0.5, 0.05), (5.0, 0.05)]
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["runs"] == 4 and all(len(r["final_return_per_seed"]) == 2 for r in summary["rows"])
    assert "point   1" in capsys.readouterr().out
    curves = np.full((2, 2, 6), np.nan)                       # [point, seed, update]
    with open(out / "sweep_curves.csv") as f:
        for r in csv.DictReader(f):
            curves[int(r["point"]), int(r["seed"]), int(r["update"]) - 1] = float(r["return_mean"] or "nan")
    # the two points' seeds train differently from update 2 on...
    assert not np.array_equal(curves[0, :, :2], curves[1, :, :2], equal_nan=True)
    # ...and the second point's rows are what a separate run of its config gives. A batch of 4
    # runs instead of 2 reassociates float32 sums, which can flip a threshold choice from update
    # 3 on (test_traced_... checks equal batches in full); the first two updates' returns pin
    # the seed streams and which rows got which hyperparameters
    config = NSACConfig(env="CartPole-v1", **tiny(6, kl_coef=5.0, entropy_coef=0.05, max_kl=0.0))
    alone = run_training(config, 2, 3, log=lambda m: None)
    np.testing.assert_allclose(curves[1, :, :2], np.asarray(alone.metrics["return_mean"])[:, :2], rtol=1e-5,
                               equal_nan=True)

    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\nnum_envs = [4, 8]\n")
    assert script.main(["--grid", str(bad), "--out", str(out)]) == 2
    assert "num_envs" in capsys.readouterr().err
