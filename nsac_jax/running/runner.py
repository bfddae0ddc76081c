"""The run driver: train a learner for N seeds and write what ``nsac train`` writes.

It owns the seed keys (:func:`seed_keys`: seed i's stream depends on the base seed and i only)
and the sharding plan (:func:`seed_plan`), the compiled chunks of updates with progress
(:func:`run_training`), checkpoints, resume and signals, the greedy evaluation
(:func:`evaluate_states`, :func:`evaluate_policy_file`) and the output files (:func:`write_curves`,
:func:`write_outputs`). The CLI, the sweep, the benchmarks and the tests all run learners
through it.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import math
import signal
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import host_env
from nsac_jax.core.rules import RuleEnsemble, greedy_actions
from nsac_jax.learning.evaluate import episode_limit, evaluate, evaluate_host_policy
from nsac_jax.policies.policy import RulePolicy, same_names
from nsac_jax.policies.tree_policy import FORMAT as TREE_FORMAT
from nsac_jax.policies.tree_policy import TreePolicy
from nsac_jax.running import checkpoint, sharding
from nsac_jax.running.learners import ALGOS
from nsac_jax.running.progress import PROGRESS_LINES, Progress, TensorBoardWriter
from nsac_jax.util.errors import UsageError
from nsac_jax.util.files import write_bytes_atomic, write_json_atomic, write_text_atomic
from nsac_jax.util.seeds import seed_key

EVAL_FOLD = 10**6  # evaluation keys: fold_in(seed key, EVAL_FOLD)


def seed_keys(base_seed: int, num_seeds: int) -> jax.Array:
    """Seed i's key depends on the base seed and i only: ``fold_in(key(S0), i)``; ``ValueError``
    unless ``base_seed`` is in [0, ``MAX_SEED``] (:mod:`nsac_jax.util.seeds`)."""
    base = seed_key(base_seed, "base_seed")
    return jnp.stack([jax.random.fold_in(base, i) for i in range(num_seeds)])


def evaluation_keys(keys: jax.Array) -> jax.Array:
    """The greedy evaluation's keys [N] of runs with seed keys ``keys`` [N]: ``fold_in(k, EVAL_FOLD)``."""
    return jax.vmap(lambda k: jax.random.fold_in(k, EVAL_FOLD))(keys)


def chunk_size(num_updates: int) -> int:
    """Largest divisor of ``num_updates`` giving at least ``PROGRESS_LINES`` chunks (or 1); it
    depends on the config alone, so a resumed run computes what an uninterrupted one does."""
    target = max(1, num_updates // PROGRESS_LINES)
    for size in range(target, 0, -1):
        if num_updates % size == 0:
            return size
    return 1


def _fmt_return(values: np.ndarray) -> str:
    finite = values[np.isfinite(values)]
    return f"{finite.mean():9.2f}" if finite.size else "      n/a"


class TrainingStopped(Exception):
    """Training ended early: interrupted by a signal or a host-callback env's worker fault past
    its restart limit (both write a checkpoint), or non-finite values."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


@dataclasses.dataclass
class Checkpointing:
    """Where and how often to checkpoint: ``out`` folder, every ``every`` updates (0: only on a
    signal), ``manifest`` facts stored with each checkpoint."""

    out: Path
    every: int
    manifest: dict


@dataclasses.dataclass
class RunOutcome:
    """What ``run_training`` returns: metrics are [seeds, updates] numpy arrays; the rate counts
    all seeds' env steps trained in this call over ``train_seconds``."""

    trainer: object
    state: object
    metrics: dict
    compile_seconds: float
    train_seconds: float
    env_steps_per_second: float
    plan: sharding.SeedPlan | None = None


def _first_nonfinite(finite: np.ndarray, first_update: int) -> tuple[int, int] | None:
    """(update number, seed) of the first False in ``finite`` [seeds, updates], or None."""
    bad = ~finite
    if not bad.any():
        return None
    update = int(np.argmax(bad.any(axis=0)))
    return first_update + update, int(np.argmax(bad[:, update]))


def seed_plan(config, num_seeds: int, devices: int | None = None):
    """The sharding plan for ``num_seeds`` runs of ``config``: host-bound envs (``EnvSpec.host_bound``,
    e.g. ``sinergym:``) run seeds one after another, every other env shards them (``sharding.plan_seeds``)."""
    return sharding.plan_seeds(num_seeds, devices, host_bound=envs.spec(config.env).host_bound,
                               num_envs=config.num_envs)


def run_training(config, num_seeds: int, base_seed: int, log=print, algo: str = "nsac",
                 checkpointing: Checkpointing | None = None, resume: Path | None = None,
                 devices: int | None = None, interactive: bool = False, on_metrics=None):
    """Train ``num_seeds`` seeds vmapped in compiled chunks of updates, with progress
    (:class:`~nsac_jax.running.progress.Progress`: a bar when ``interactive``, else about 20
    lines through ``log``); ``on_metrics(chunk)`` receives each chunk's metrics ([seeds, updates]).

    Checkpoints (``checkpointing``) are written at chunk boundaries every ``every`` updates and on
    SIGINT/SIGTERM (then ``TrainingStopped`` is raised); ``resume`` continues from the newest valid
    checkpoint in that folder. The chunking depends on the config alone, so a resumed run computes
    exactly what an uninterrupted one does. Non-finite values inside training raise
    ``TrainingStopped`` naming the update and seed (no checkpoint of that state is written).
    A worker fault of a host-callback env past its restart limit (``envs.host_env.HostEnvFault``)
    checkpoints the last good update and raises ``TrainingStopped`` with the fault's exit status.
    The seeds are sharded over ``devices`` local devices per process (``nsac_jax.running.sharding``);
    checkpoints and the returned state and metrics are host arrays of the ``num_seeds`` seeds.
    A learner whose update changes shape during the run (``trainer.phases()``, e.g. SYMPOL's
    growing rollouts) gets one compiled chunk function per phase; chunks never span phases.
    -> RunOutcome.
    """
    trainer = ALGOS[algo].make_trainer(config)
    plan = seed_plan(config, num_seeds, devices)
    keys = plan.put(seed_keys(base_seed, num_seeds))
    phases = trainer.phases()
    total = sum(p.updates for p in phases)
    t0 = time.perf_counter()
    init = plan.compile(trainer.init, keys)
    state = init(keys)
    jax.block_until_ready(state)
    compile_seconds = time.perf_counter() - t0
    pieces, done = [], 0
    if resume is not None:
        found = checkpoint.latest_valid(resume, log)
        if found is None:
            raise UsageError(f"--resume: no valid checkpoint in {resume}/checkpoints")
        manifest, data = found
        try:
            state, saved_metrics = checkpoint.restore(plan.gather(state), data)
        except (ValueError, KeyError) as e:  # e.g. written by a version whose learner state had other fields
            raise UsageError(f"--resume: the checkpoint at update {manifest['update']} in {resume} does not fit this "
                             f"version's training state ({e}); start a new run") from e
        state = plan.put(state)
        done = int(manifest["update"])
        pieces.append(saved_metrics)
        log(f"resumed from checkpoint at update {done}")

    def compiled(phase):
        """The phase's chunk size and its compiled chunk of updates (compile time counted)."""
        nonlocal compile_seconds
        t1 = time.perf_counter()
        size = chunk_size(phase.updates)
        run = plan.compile(lambda s, first: trainer.run(s, size, phase.setting, first), state,
                           plan.put_shared(np.int32(done)), shared=1)   # first: the chunk's first update, unbatched
        compile_seconds += time.perf_counter() - t1
        return size, run

    def merged():
        return {k: np.concatenate([p[k] for p in pieces], axis=1) for k in pieces[0]} if pieces else {}

    def save_checkpoint():
        payload = {"state": plan.gather(state), "metrics": merged()}
        if plan.is_main:
            checkpoint.save(checkpointing.out, done, payload, checkpointing.manifest)

    stop = {"signal": None}

    def on_signal(signum, frame):
        stop["signal"] = signal.Signals(signum).name

    handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)} if checkpointing else {}
    last_saved = done
    trained_steps = 0  # env steps per seed trained in this call
    compile_before = compile_seconds
    progress = Progress(total, done, log, interactive)
    t_start = time.perf_counter()
    try:
        phase_start = 0
        for index, phase in enumerate(phases):
            phase_end = phase_start + phase.updates
            if done >= phase_end:
                phase_start = phase_end
                continue
            chunk, run = compiled(phase)
            shape = (f"{total} updates of {phase.steps_per_update} env steps per seed" if len(phases) == 1 else
                     f"phase {index + 1}/{len(phases)}: {phase.updates} updates of {phase.steps_per_update} env steps per seed")
            log(f"compiled in {compile_seconds:.1f} s; {shape}, {num_seeds} seed(s) on {plan.num_devices} device(s)"
                + (f", each seed's {config.num_envs} envs split over {plan.env_devices}" if plan.env_devices > 1 else ""))
            while done < phase_end:
                try:
                    new_state, metrics = run(state, plan.put_shared(np.int32(done)))
                    metrics = plan.gather(metrics)
                except Exception as e:  # a host-callback env gave up on its workers: stop cleanly
                    fault = host_env.as_fault(e)
                    if fault is None or not checkpointing:
                        raise
                    save_checkpoint()
                    raise TrainingStopped(f"{fault}; checkpoint of update {done} saved; resume with: "
                                          f"nsac train --resume {checkpointing.out}", fault.exit_code) from None
                if "finite" in metrics:
                    where = _first_nonfinite(np.asarray(metrics["finite"]), done + 1)
                    if where is not None:
                        kept = f"; last good checkpoint: update {last_saved}" if checkpointing and last_saved else ""
                        raise TrainingStopped(f"non-finite value (NaN or inf) in training at update {where[0]}, seed {where[1]}{kept}", 1)
                state, done = new_state, done + chunk
                trained_steps += chunk * phase.steps_per_update
                pieces.append(metrics)
                if on_metrics is not None:
                    on_metrics(metrics)
                elapsed = time.perf_counter() - t_start - (compile_seconds - compile_before)
                rate = num_seeds * trained_steps / max(elapsed, 1e-9)
                rules = f"  rules {int(metrics['rules'][:, -1].mean()):3d}" if "rules" in metrics else ""
                progress.advance(done, f"env steps {int(metrics['env_steps'][0, -1]):9d}  return "
                                 f"{_fmt_return(metrics['return_mean'][:, -1])}{rules}  {rate:9.0f} steps/s"
                                 f"{host_env.progress_note(state)}")
                if checkpointing and ((checkpointing.every and done - last_saved >= checkpointing.every) or stop["signal"]):
                    save_checkpoint()
                    last_saved = done
                if stop["signal"] and done < total:
                    raise TrainingStopped(
                        f"{stop['signal']}: stopped at update {done}/{total}, checkpoint saved; "
                        f"resume with: nsac train --resume {checkpointing.out}", 130 if stop["signal"] == "SIGINT" else 143)
            phase_start = phase_end
    finally:
        progress.close()
        for sig, old in handlers.items():
            signal.signal(sig, old)
    train_seconds = time.perf_counter() - t_start - (compile_seconds - compile_before)
    rate = num_seeds * trained_steps / max(train_seconds, 1e-9)
    return RunOutcome(trainer, plan.gather(state), merged(), compile_seconds, train_seconds, rate, plan)


def evaluate_states(trainer, states, base_seed: int, num_episodes: int, plan=None, stochastic: bool = False) -> np.ndarray:
    """Greedy (``stochastic``: sampled, see :func:`evaluate_runs`) returns [seeds, episodes] of the
    trained policies in vmapped train states (host arrays), on the devices of ``plan`` (default:
    :func:`seed_plan` on one device, which runs the seeds of a ``sinergym:`` env one after another)."""
    num_seeds = jax.tree.leaves(states)[0].shape[0]
    plan = plan if plan is not None else seed_plan(trainer.config, num_seeds, devices=1)
    return evaluate_runs(trainer, states, seed_keys(base_seed, num_seeds), num_episodes, plan, stochastic)


def evaluate_runs(trainer, states, keys: jax.Array, num_episodes: int, plan, stochastic: bool = False) -> np.ndarray:
    """Greedy returns [runs, episodes] of runs whose seed keys are ``keys`` [runs] (evaluated
    with :func:`evaluation_keys`), their states stacked on the leading axis, on ``plan``;
    ``stochastic``: of the learner's stochastic policy (``trainer.sample``) on the same episodes."""
    limit = episode_limit(trainer.env_params)

    def one(key, state):
        sample = (lambda k, obs, mask: trainer.sample(state, k, obs, mask)) if stochastic else None
        return evaluate(key, trainer.env, trainer.env_params, lambda obs, mask: trainer.greedy(state, obs, mask),
                        num_episodes, limit, trainer.masked, sample)

    return np.asarray(plan.map(one, evaluation_keys(keys), states))


def checked_spec(policy, env_id: str) -> envs.EnvSpec:
    """``env_id``'s spec, once it is known to fit ``policy`` (same observation and action names,
    masks where the policy was trained with them); ``UsageError`` naming the flag otherwise."""
    if not envs.is_known(env_id):
        raise UsageError(f"--env: {envs.unknown_message(env_id)}")
    spec = envs.spec(env_id)
    if not same_names(policy, spec):
        raise UsageError(f"--policy: the policy is for {policy.env!r}, not for --env {env_id!r} "
                         "(different observation or action names)")
    if getattr(policy, "action_mask", False) and not spec.has_action_mask:
        raise UsageError(f"--env: the policy was trained with action masks and {env_id!r} has none")
    return spec


def _greedy_returns(key: jax.Array, ensemble, env, params, episodes: int, masked: bool) -> jax.Array:
    """Greedy returns [episodes] of a rule ensemble ([A, K, C]) on ``env``."""
    return evaluate(key, env, params, lambda obs, mask: greedy_actions(ensemble, obs, mask), episodes,
                    episode_limit(params), masked)


@functools.partial(jax.jit, static_argnames=("env_id", "registration", "episodes", "masked"))
def _cached_greedy_returns(key: jax.Array, ensemble, env_id: str, registration, episodes: int,
                           masked: bool) -> jax.Array:
    """``_greedy_returns`` on a jittable env, compiled once per env (``registration``: the id's
    ``envs.registration`` token), episode count, mask flag and ensemble shape (the rules and
    weights are arguments, not constants): evaluating many policy files of one shape, or one
    policy's weights many times, compiles once. jax keeps each compilation for the process."""
    return _greedy_returns(key, ensemble, *envs.make(env_id), episodes, masked)


def greedy_rollouts(env_id: str, episodes: int, seed: int, masked: bool) -> Callable[[RuleEnsemble], np.ndarray]:
    """``ensemble [A, K, C] -> returns [episodes]`` (float64): the greedy returns of rule ensembles
    on ``episodes`` episodes of ``seed``. On a jittable env the rollout is compiled once per env
    registration, episode count, mask flag and ensemble shape for the process
    (``_cached_greedy_returns``); on a host-callback env once per returned function, whose env
    (and its workers) it holds."""
    key = seed_key(seed)
    if not envs.spec(env_id).host_bound:
        registration = envs.registration(env_id)
        return lambda ensemble: np.asarray(
            _cached_greedy_returns(key, ensemble, env_id, registration, episodes, masked), np.float64)
    env, params = envs.make(env_id)
    run = jax.jit(lambda ensemble: _greedy_returns(key, ensemble, env, params, episodes, masked))
    return lambda ensemble: np.asarray(run(ensemble), np.float64)


def evaluate_policy_file(policy, env_id: str, episodes: int, seed: int) -> dict:
    """Greedy evaluation of a loaded policy (a ``RulePolicy``, jitted, or any object with numpy
    ``act(obs [M, d])``, such as a Q-table, stepped from the host) on ``env_id``. A policy made
    for another env is refused unless that env has the same observation and action names (a
    transfer, e.g. a policy trained on ``HVAC-1Zone-v0`` run in real Sinergym's
    ``sinergym:Eplus-5zone-hot-discrete-v1``); the result then names ``policy_env``."""
    spec = checked_spec(policy, env_id)
    masked = bool(getattr(policy, "action_mask", False))
    if isinstance(policy, RulePolicy):
        returns = greedy_rollouts(env_id, episodes, seed, masked)(policy.ensemble)
    else:
        env, params = envs.make(env_id)
        returns = evaluate_host_policy(seed_key(seed), env, params, policy.act, episodes, episode_limit(params),
                                       masked)
    returns = np.asarray(returns, np.float64)
    result = {"env": env_id, "episodes": episodes, "return_mean": float(returns.mean()), "return_std": float(returns.std())}
    if spec.has_exact_return:
        result["exact_return"] = exact_policy_return(policy, env_id)
    return result if policy.env == env_id else {**result, "policy_env": policy.env}


def policy_return(policy, env_id: str, episodes: int, seed: int, exact: bool | None = None) -> float:
    """A loaded policy's greedy return on ``env_id``: the exact expected return with ``exact``
    (default: whenever the env has one), else the mean over ``episodes`` episodes from ``seed``
    (``evaluate_policy_file``)."""
    exact = checked_spec(policy, env_id).has_exact_return if exact is None else exact
    return exact_policy_return(policy, env_id) if exact else evaluate_policy_file(policy, env_id, episodes, seed)["return_mean"]


_greedy_actions = jax.jit(greedy_actions)  # compiled once per ensemble shape, not per call


def exact_policy_return(policy, env_id: str) -> float:
    """Exact expected return of a loaded policy's greedy actions (a ``RulePolicy`` or any object
    with numpy ``act(obs [M, d])``) on an env that has one (``EnvSpec.has_exact_return``, e.g.
    Blackjack's dynamic programme); ``UsageError`` where the env does not fit or has none."""
    if not checked_spec(policy, env_id).has_exact_return:
        raise UsageError(f"--env: {env_id!r} has no exact return")
    env, params = envs.make(env_id)
    if isinstance(policy, RulePolicy):
        return env.exact_return(params, lambda obs: _greedy_actions(policy.ensemble, obs))
    return env.exact_return(params, policy.act)


CURVE_COLUMNS = ("entropy", "kl", "kl_coef", "rules", "rules_changed", "replacement_accepted", "value_loss", "reward_max",
                 "step_scale", "validation_gain", "anchor_kl", "lr_scale",
                 "plateau_return", "greedy_return")


def _cell(value) -> str:
    value = float(value)
    return f"{value:.6g}" if math.isfinite(value) else ""


def write_curves(out: Path, metrics: dict) -> None:
    """``curves.csv`` (seed, update, env_steps, return_mean of the training policy, then each of
    :data:`CURVE_COLUMNS` the learner reports) and ``curves.png``."""
    buf = io.StringIO()
    w = csv.writer(buf)
    extra = [c for c in CURVE_COLUMNS if c in metrics]
    w.writerow(["seed", "update", "env_steps", "return_mean", *extra])
    returns, steps = metrics["return_mean"], metrics["env_steps"]
    for s in range(returns.shape[0]):
        for u in range(returns.shape[1]):
            w.writerow([s, u + 1, int(steps[s, u]), _cell(returns[s, u]), *(_cell(metrics[c][s, u]) for c in extra)])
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


def seed_policies(trainer, states, seeds: int) -> list[dict | None]:
    """Each seed's policy file (``trainer.policy_json`` of seed i's state, None for a learner
    without one) from vmapped train states with ``seeds`` on the leading axis."""
    return [trainer.policy_json(jax.tree.map(lambda leaf: leaf[i], states)) for i in range(seeds)]


def policy_complexity(policy: dict) -> dict | None:
    """The size of a policy file's policy (rules: ``rules``, ``conditions``, ``parameters`` of the
    canonical form; trees: ``nodes``, ``parameters``, ...), None for a format without one."""
    fmt = policy.get("format", "")
    if fmt.startswith("nsac-policy/"):
        return RulePolicy.from_dict(policy).complexity()
    if fmt == TREE_FORMAT:
        return TreePolicy.from_dict(policy).complexity()
    return None


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """The facts of a run besides the learner's config, saved beside it in ``config.json``:
    the learner ``algo``, the number of ``seeds``, the base ``seed``, the greedy
    ``eval_episodes`` per seed (0 skips) and ``checkpoint_every`` updates (0: only on a signal)."""

    algo: str = "nsac"
    seeds: int = 1
    seed: int = 0
    eval_episodes: int = 100
    checkpoint_every: int = 0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def train_and_write(config, settings: RunSettings, out: Path, resume: bool = False, devices: int | None = None,
                    log=print, interactive: bool = False, tensorboard: Path | None = None) -> dict | None:
    """Train ``settings.seeds`` seeds of ``config`` (continuing the checkpoint in ``out`` when
    ``resume``), evaluate them greedily and write ``summary.json``, ``curves.csv/png`` and
    ``policy_seed{i}.json`` into ``out``; -> the summary (None on a non-main process).
    Progress is a bar when ``interactive``, else periodic lines through ``log``; ``tensorboard``
    names a folder for TensorBoard event files of the training metrics.
    Raises ``TrainingStopped`` on a signal or non-finite values (checkpoint kept)."""
    distributed = jax.distributed.is_initialized()
    main = jax.process_index() == 0
    run = settings.to_dict()
    seeds = settings.seeds
    checkpointing = Checkpointing(out, run["checkpoint_every"], {"config": config.to_dict(), **run})
    board = TensorBoardWriter(tensorboard) if tensorboard is not None and main else None
    try:
        outcome = run_training(config, seeds, run["seed"], log, run["algo"], checkpointing, out if resume else None,
                               devices, interactive, board.write if board else None)
    finally:
        if board is not None:
            board.close()
    trainer, state, metrics = outcome.trainer, outcome.state, outcome.metrics
    complexity = []
    own = set(outcome.plan.local_seeds() if distributed else range(seeds))  # each host writes its own seeds
    for i, policy in enumerate(seed_policies(trainer, state, seeds)):
        if policy is not None:
            if i in own:
                write_json_atomic(out / f"policy_seed{i}.json", policy)
            size = policy_complexity(policy)
            if size is not None:
                complexity.append(size)
    final = stochastic = None
    if run["eval_episodes"] > 0:
        log(f"evaluating {run['eval_episodes']} greedy and {run['eval_episodes']} stochastic episodes per seed ...")
        final = evaluate_states(trainer, state, run["seed"], run["eval_episodes"], outcome.plan).mean(axis=1)
        stochastic = evaluate_states(trainer, state, run["seed"], run["eval_episodes"], outcome.plan,
                                     stochastic=True).mean(axis=1)
    summary = {
        "env": config.env,
        "algo": run["algo"],
        "seeds": seeds,
        "total_env_steps": int(metrics["env_steps"][0, -1]),
        "compile_seconds": outcome.compile_seconds,
        "train_seconds": outcome.train_seconds,
        "env_steps_per_second": outcome.env_steps_per_second,
        "final_return_mean": None if final is None else float(final.mean()),
        "final_return_std": None if final is None else float(final.std()),
        "final_return_per_seed": None if final is None else [float(v) for v in final],
        "final_return_stochastic_mean": None if stochastic is None else float(stochastic.mean()),
        "final_return_stochastic_std": None if stochastic is None else float(stochastic.std()),
        "final_return_stochastic_per_seed": None if stochastic is None else [float(v) for v in stochastic],
        "complexity": {k: float(np.mean([c[k] for c in complexity])) for k in complexity[0]} if complexity else None,
        "complexity_per_seed": complexity or None,
        "jax_version": jax.__version__,
        "devices": [str(d) for d in outcome.plan.devices],
        **host_env.summary_fields(state),
    }
    if distributed:
        summary["processes"] = jax.process_count()
        write_json_atomic(out / f"summary_process{jax.process_index()}.json",
                          {**summary, "local_seeds": outcome.plan.local_seeds()})
    if not main:
        return None
    write_curves(out, metrics)
    write_json_atomic(out / "summary.json", summary)
    if final is not None:
        log(f"final greedy return: {final.mean():.2f} +- {final.std():.2f}, stochastic {stochastic.mean():.2f} "
            f"+- {stochastic.std():.2f} over {seeds} seed(s)")
    log(f"wrote {out}/summary.json, curves.csv, curves.png, config.json, policy_seed*.json")
    return summary
