"""``nsac train`` and ``nsac eval``: build the config, run the seeds in compiled chunks with
progress lines, evaluate greedily, and write the contract's output files atomically."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import sys
import time
import tomllib
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from nsac_jax.algos import ALGOS
from nsac_jax.cli import UsageError
from nsac_jax.evaluate import episode_limit, evaluate
from nsac_jax.files import write_bytes_atomic, write_json_atomic, write_text_atomic
from nsac_jax.policy import RulePolicy
from nsac_jax.presets import preset
from nsac_jax.rules import greedy_actions

FLAG_FIELDS = {
    "total_steps": "total_steps", "rules": "num_rules", "max_conditions": "max_conditions",
    "num_envs": "num_envs", "rollout_steps": "rollout_steps", "warm_start_steps": "warm_start_steps",
}
PROGRESS_LINES = 20


def seed_keys(base_seed: int, num_seeds: int) -> jax.Array:
    """Seed i's key depends on the base seed and i only: ``fold_in(key(S0), i)``."""
    base = jax.random.key(base_seed)
    return jnp.stack([jax.random.fold_in(base, i) for i in range(num_seeds)])


def resolve_config(args):
    """Preset of the env, then the TOML file, then the flags, into the ``--algo``'s config class;
    validated (UsageError on bad input)."""
    if args.algo not in ALGOS:
        raise UsageError(f"--algo: unknown learner {args.algo!r}; available: {', '.join(ALGOS)}")
    config_cls = ALGOS[args.algo].config_cls
    if args.env not in envs.list_envs() and not args.env.startswith("sinergym:"):
        raise UsageError(f"--env: unknown environment {args.env!r}; valid ids: {', '.join(envs.list_envs())}")
    values = {"env": args.env, **(preset(args.env) if args.algo == "nsac" else {})}
    if args.config:
        try:
            with open(args.config, "rb") as f:
                values.update(tomllib.load(f))
        except OSError as e:
            raise UsageError(f"--config: cannot read {args.config}: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise UsageError(f"--config: {args.config} is not valid TOML ({e})") from None
    known = {f.name for f in dataclasses.fields(config_cls)}
    for flag, field in FLAG_FIELDS.items():
        if getattr(args, flag) is not None:
            if field not in known:
                raise UsageError(f"--{flag.replace('_', '-')}: not a setting of --algo {args.algo}")
            values[field] = getattr(args, flag)
    try:
        config = config_cls.from_dict(values)
        config.validate(envs.spec(config.env).obs_dim)
    except ValueError as e:
        raise UsageError(f"nsac train: {e}") from None
    return config


def _chunk_size(num_updates: int) -> int:
    """Largest divisor of ``num_updates`` giving at least ``PROGRESS_LINES`` chunks (or 1)."""
    target = max(1, num_updates // PROGRESS_LINES)
    for size in range(target, 0, -1):
        if num_updates % size == 0:
            return size
    return 1


def _fmt_return(values: np.ndarray) -> str:
    finite = values[np.isfinite(values)]
    return f"{finite.mean():9.2f}" if finite.size else "      n/a"


def run_training(config, num_seeds: int, base_seed: int, log=print, algo: str = "nsac"):
    """Train ``num_seeds`` seeds vmapped in compiled chunks. -> (trainer, final state, metrics
    dict of [seeds, updates] numpy arrays, compile_seconds, train_seconds)."""
    trainer = ALGOS[algo].make_trainer(config)
    keys = seed_keys(base_seed, num_seeds)
    chunk = _chunk_size(config.num_updates)
    t0 = time.perf_counter()
    init = jax.jit(jax.vmap(trainer.init)).lower(keys).compile()
    state = init(keys)
    jax.block_until_ready(state)
    init_seconds = time.perf_counter() - t0
    t1 = time.perf_counter()
    run = jax.jit(jax.vmap(lambda s: trainer.run(s, chunk))).lower(state).compile()
    compile_seconds = init_seconds + time.perf_counter() - t1
    log(f"compiled in {compile_seconds:.1f} s; {config.num_updates} updates of {config.steps_per_update} env steps per seed, {num_seeds} seed(s)")
    pieces = []
    t_start = time.perf_counter()
    for done in range(chunk, config.num_updates + 1, chunk):
        state, metrics = run(state)
        metrics = jax.device_get(metrics)
        pieces.append(metrics)
        elapsed = time.perf_counter() - t_start
        steps = int(metrics["env_steps"][0, -1])
        rate = num_seeds * (done * config.steps_per_update) / max(elapsed, 1e-9)
        rules = f"  rules {int(metrics['rules'][:, -1].mean()):3d}" if "rules" in metrics else ""
        log(f"update {done:6d}/{config.num_updates}  env steps {steps:9d}  return {_fmt_return(metrics['return_mean'][:, -1])}"
            f"{rules}  {rate:9.0f} steps/s")
    train_seconds = time.perf_counter() - t_start
    merged = {k: np.concatenate([p[k] for p in pieces], axis=1) for k in pieces[0]}
    return trainer, state, merged, compile_seconds, train_seconds


def evaluate_states(trainer, states, base_seed: int, num_episodes: int) -> np.ndarray:
    """Greedy returns [seeds, episodes] of the trained policies in vmapped train states."""
    limit = episode_limit(trainer.env_params)

    def one(key, state):
        return evaluate(key, trainer.env, trainer.env_params, lambda obs: trainer.greedy(state, obs), num_episodes, limit)

    num_seeds = jax.tree.leaves(states)[0].shape[0]
    keys = jax.vmap(lambda k: jax.random.fold_in(k, 10**6))(seed_keys(base_seed, num_seeds))
    return np.asarray(jax.jit(jax.vmap(one))(keys, states))


def evaluate_policy_file(policy: RulePolicy, env_id: str, episodes: int, seed: int) -> dict:
    """Greedy evaluation of a loaded policy on ``env_id``; refuses a policy made for another env."""
    if env_id not in envs.list_envs():
        raise UsageError(f"--env: unknown environment {env_id!r}; valid ids: {', '.join(envs.list_envs())}")
    spec = envs.spec(env_id)
    if policy.env != env_id or tuple(policy.feature_names) != spec.feature_names:
        raise UsageError(f"--policy: the policy is for {policy.env!r}, not for --env {env_id!r}")
    env, params = envs.make(env_id)
    ens = policy.ensemble
    returns = jax.jit(
        lambda k: evaluate(k, env, params, lambda obs: greedy_actions(ens, obs), episodes, episode_limit(params))
    )(jax.random.key(seed))
    returns = np.asarray(returns, np.float64)
    return {"env": env_id, "episodes": episodes, "return_mean": float(returns.mean()), "return_std": float(returns.std())}


def write_curves(out: Path, metrics: dict) -> None:
    """``curves.csv`` (seed, update, env_steps, return_mean) and ``curves.png``."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["seed", "update", "env_steps", "return_mean"])
    returns, steps = metrics["return_mean"], metrics["env_steps"]
    for s in range(returns.shape[0]):
        for u in range(returns.shape[1]):
            r = returns[s, u]
            w.writerow([s, u + 1, int(steps[s, u]), f"{r:.6g}" if math.isfinite(r) else ""])
    write_text_atomic(out / "curves.csv", buf.getvalue())

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    x = steps[0]
    with warnings.catch_warnings():  # all-NaN columns before the first finished episode
        warnings.simplefilter("ignore", RuntimeWarning)
        mean, lo, hi = np.nanmean(returns, 0), np.nanmin(returns, 0), np.nanmax(returns, 0)
    ax.fill_between(x, lo, hi, alpha=0.25, label="min-max over seeds")
    ax.plot(x, mean, label=f"mean over {returns.shape[0]} seed(s)")
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("episode return (training policy)")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_bytes_atomic(out / "curves.png", buf.getvalue())


def cmd_train(args) -> None:
    if args.resume or args.checkpoint_every:
        raise UsageError("--checkpoint-every/--resume: checkpointing is not available in this version")
    if args.devices is not None and args.devices > len(jax.local_devices()):
        raise UsageError(f"--devices: expected at most {len(jax.local_devices())} (local devices), got {args.devices}")
    config = resolve_config(args)
    out = Path(args.out)
    spec = envs.spec(config.env)
    write_json_atomic(out / "config.json", {"algo": args.algo, "seeds": args.seeds, "seed": args.seed,
                                            "eval_episodes": args.eval_episodes, **config.to_dict()})

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    trainer, state, metrics, compile_s, train_s = run_training(config, args.seeds, args.seed, log, args.algo)
    complexity = []
    for i in range(args.seeds):
        policy = trainer.policy_json(jax.tree.map(lambda leaf: leaf[i], state), spec)
        if policy is not None:
            write_json_atomic(out / f"policy_seed{i}.json", policy)
            if policy.get("format") == "nsac-policy/1":
                complexity.append(RulePolicy.from_dict(policy).complexity())
    write_curves(out, metrics)
    final = None
    if args.eval_episodes > 0:
        log(f"evaluating {args.eval_episodes} greedy episodes per seed ...")
        final = evaluate_states(trainer, state, args.seed, args.eval_episodes).mean(axis=1)
    total_steps = int(metrics["env_steps"][0, -1])
    summary = {
        "env": config.env,
        "algo": args.algo,
        "seeds": args.seeds,
        "total_env_steps": total_steps,
        "compile_seconds": compile_s,
        "train_seconds": train_s,
        "env_steps_per_second": args.seeds * (total_steps - getattr(config, "warm_start_steps", 0)) / max(train_s, 1e-9),
        "final_return_mean": None if final is None else float(final.mean()),
        "final_return_std": None if final is None else float(final.std()),
        "final_return_per_seed": None if final is None else [float(v) for v in final],
        "complexity": {k: float(np.mean([c[k] for c in complexity])) for k in ("rules", "conditions", "parameters")} if complexity else None,
        "complexity_per_seed": complexity or None,
        "jax_version": jax.__version__,
        "devices": [str(d) for d in jax.local_devices()],
    }
    write_json_atomic(out / "summary.json", summary)
    if final is not None:
        log(f"final greedy return: {final.mean():.2f} +- {final.std():.2f} over {args.seeds} seed(s)")
    log(f"wrote {out}/summary.json, curves.csv, curves.png, config.json, policy_seed*.json")
