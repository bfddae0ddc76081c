"""Shared by table1.py, ablation.py and robustness.py: run one cell (a config, N seeds) through the same
``run_training`` and greedy evaluation as ``nsac train``, and a resumable result store."""

from __future__ import annotations

import argparse
import ast
import fcntl
import functools
import hashlib
import json
import shutil
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import blackjack, hvac
from nsac_jax.running import checkpoint
from nsac_jax.running.learners import ALGOS
from nsac_jax.running.runner import (
    Checkpointing,
    TrainingStopped,
    evaluate_states,
    policy_complexity,
    run_training,
    seed_policies,
    write_curves,
)
from nsac_jax.util.files import write_json_atomic

RESULTS = Path(__file__).parent / "results"
REPOSITORY = Path(__file__).resolve().parents[1]
CODE_ROOTS = (Path(__file__).parents[1] / "nsac_jax", Path(__file__).parents[1] / "envs")


class OneLineParser(argparse.ArgumentParser):
    """A benchmark script's parser: bad input exits with status 2 and one line on stderr, no usage dump."""

    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr, flush=True)
        raise SystemExit(2)


def repo_relative(path: Path) -> str:
    """``path`` as stored in a result file: relative to the repository when inside it, else as given."""
    resolved = Path(path).resolve()
    return str(resolved.relative_to(REPOSITORY)) if resolved.is_relative_to(REPOSITORY) else str(path)


def code_fingerprint(roots=CODE_ROOTS) -> str:
    """16 hex digits of sha256 over the code that produces a cell's figures: every ``.py`` file under
    ``roots`` (the package and the envs), by path and parsed, docstrings dropped. Comments never reach
    the AST, so an edit of prose keeps the fingerprint and any edit of code changes it."""
    digest = hashlib.sha256()
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                body = getattr(node, "body", None)
                if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                        and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
                    node.body = body[1:] or [ast.Pass()]
            digest.update(f"{path.relative_to(root.parent).as_posix()}\0{ast.dump(tree)}\0".encode())
    return digest.hexdigest()[:16]


@functools.cache
def running_code() -> str:
    """The fingerprint of the code this process runs: read once, at the first store it opens (a
    later edit of the files does not change what the process already imported)."""
    return code_fingerprint()


def add_any_code_flag(parser) -> None:
    """The ``--any-code`` flag of every script that keeps a :class:`Store`."""
    parser.add_argument("--any-code", action="store_true",
                        help="reuse stored cells whatever code produced them (default: only cells of the current "
                             "code's fingerprint; cells stored before fingerprints count as other code)")


def register_short_hvac(num_days: int) -> dict[str, str]:
    """Register ``HVAC-<n>Zone-v0-<d>d`` (the surrogates with ``num_days``-day episodes) in this
    process; -> {full id: short id}."""
    ids = {}
    for zones in (1, 5):
        full, short = f"HVAC-{zones}Zone-v0", f"HVAC-{zones}Zone-v0-{num_days}d"

        def factory(zones=zones):
            env = hvac.HVACEnv(zones)
            return env, env.default_params.replace(max_steps_in_episode=num_days * hvac.STEPS_PER_DAY)

        envs.register(short, factory, hvac.feature_names(zones), hvac.ACTION_NAMES, family=full)
        ids[full] = short
    return ids


def make_config(algo: str, env_id: str, total_steps: int, **overrides):
    """The learner's config for ``env_id`` as ``nsac train`` resolves it (the env's per-env
    defaults), with ``total_steps`` and ``overrides``."""
    values = {"env": env_id, **overrides, "total_steps": total_steps}
    return ALGOS[algo].config_cls.from_dict(values)


def blackjack_exact_values(trainer, states) -> np.ndarray:
    """Exact expected return (DP over the infinite deck) of each seed's greedy policy."""
    grid = jnp.asarray(blackjack.observation_grid())
    hits = jax.jit(jax.vmap(trainer.greedy, in_axes=(0, None)))(states, grid)
    params = trainer.env_params
    return np.array([blackjack.policy_value(params, np.asarray(h).reshape(blackjack.POLICY_SHAPE)) for h in hits])


CELL_CHECKPOINTS = 5  # checkpoints per cell: a crash loses at most a fifth of its training


def train_resumably(algo: str, config, seeds: int, base_seed: int, log, checkpoints: Path | None):
    """``run_training``, checkpointed ``CELL_CHECKPOINTS`` times per run (and on SIGINT/SIGTERM)
    into ``checkpoints`` (a folder for this one cell, :meth:`Store.checkpoint_dir`; not after every
    chunk, since a replay learner's state holds its buffer) and resumed from there when an earlier
    run of the cell was interrupted (``run_cell`` removes the folder once the cell's record is made,
    so a stop during its evaluation keeps them too). A signal or worker
    fault exits with one line (status 130/143, or the fault's) that says to rerun the command.
    -> (RunOutcome, the update resumed from or None)."""
    if checkpoints is None:
        return run_training(config, seeds, base_seed, log, algo), None
    every = max(1, config.num_updates // CELL_CHECKPOINTS)
    found = checkpoint.latest_valid(checkpoints, log)
    resumed = int(found[0]["update"]) if found else None
    try:
        outcome = run_training(config, seeds, base_seed, log, algo, checkpointing=Checkpointing(checkpoints, every, {}),
                               resume=checkpoints if found else None)
    except TrainingStopped as stopped:
        print(f"{Path(sys.argv[0]).name}: {str(stopped).partition('; resume with')[0]}; rerun the same command to "
              f"resume this cell from {checkpoints}", file=sys.stderr, flush=True)
        raise SystemExit(stopped.exit_code) from None
    return outcome, resumed


def run_cell(algo: str, config, seeds: int, episodes: int, log, exact_blackjack: bool = False,
             base_seed: int = 0, out: Path | None = None, checkpoints: Path | None = None) -> dict:
    """Train ``seeds`` seeds (vmapped) from ``base_seed`` (as ``nsac train --seed``), evaluate
    greedily (evaluation keys from the same base seed); when ``out`` is given, write the per-update
    diagnostics (``curves.csv``, ``curves.png``) and every seed's policy file (``policy_seed{i}.json``,
    as ``nsac train`` writes them, for ``nsac rules``/``eval``/``prune``) there; with ``checkpoints``
    (:meth:`Store.checkpoint_dir`) an interrupted cell resumes from its last checkpoint and computes exactly
    what an uninterrupted run does (:func:`train_resumably`). -> the cell's record (with
    ``resumed_from_update`` when resumed: its train and wall times then cover only this run)."""
    start = time.perf_counter()
    outcome, resumed = train_resumably(algo, config, seeds, base_seed, log, checkpoints)
    trainer, state = outcome.trainer, outcome.state
    if exact_blackjack:
        per_seed = blackjack_exact_values(trainer, state)
        evaluation = "exact expected return of the greedy policy (DP)"
    else:
        per_seed = evaluate_states(trainer, state, base_seed, episodes).mean(axis=1)
        evaluation = f"{episodes} greedy episodes per seed"
    record = {
        "algo": algo, "env": config.env, "seeds": seeds,
        "env_steps_per_seed": int(outcome.metrics["env_steps"][0, -1]),
        "return_mean": float(np.mean(per_seed)), "return_std": float(np.std(per_seed)),
        "return_per_seed": [float(v) for v in per_seed], "evaluation": evaluation,
        "compile_seconds": outcome.compile_seconds, "train_seconds": outcome.train_seconds,
        "env_steps_per_second": outcome.env_steps_per_second,
        "config": config.to_dict(), "jax_version": jax.__version__,
    }
    policies = seed_policies(trainer, state, seeds)
    size = "parameters" if algo == "nsac" else "nodes" if algo in ("sympol", "dsdt") else None
    if size is not None:
        values = [policy_complexity(policy)[size] for policy in policies]
        record[f"{size}_mean"], record[f"{size}_per_seed"] = float(np.mean(values)), values
    if out is not None:
        write_curves(out, outcome.metrics)
        for i, policy in enumerate(policies):
            if policy is not None:
                write_json_atomic(out / f"policy_seed{i}.json", policy)
    if resumed is not None:
        record["resumed_from_update"] = resumed
    if checkpoints is not None:
        shutil.rmtree(checkpoints, ignore_errors=True)
    record["wall_seconds"] = time.perf_counter() - start
    return record


def cell_settings(seeds: int, total_steps: int, episodes: int, config) -> dict:
    """What identifies a ``table1.py`` cell (and a ``trees.py`` cell, which looks it up there): seeds
    from base seed 0, budget, greedy evaluation episodes and the full resolved config."""
    return {"seeds": seeds, "total_steps": total_steps, "episodes": episodes, "config": config.to_dict()}


def batch_settings(seeds: int, base_seed: int, episodes: int, config) -> dict:
    """What identifies a batch of ``seeds`` vmapped seeds from ``base_seed``: its resolved config and
    greedy evaluation episodes (the settings under which ``robustness.py`` stores it and
    ``table1.py`` finds it)."""
    return {"seeds": seeds, "base_seed": base_seed, "episodes": episodes, "config": config.to_dict()}


class Store:
    """Cells in one JSON file; a cell is reused when its ``settings`` match and it was produced by
    the current code (resumable runs). Each cell records ``code``, the :func:`code_fingerprint` of the
    code that produced it, so that after a numeric change the old cells are rerun, not reused as
    "done already"; ``any_code=True`` reuses them anyway (e.g. after a change known not to move a
    figure). Reports read every cell, whatever its code.

    Writes re-read the file under an exclusive lock and change only their own key, so two
    benchmark processes filling different cells of one file do not drop each other's cells."""

    def __init__(self, path: Path, any_code: bool = False):
        self.path = path
        self.code = running_code()
        self.any_code = any_code
        self.data = self._read()

    def _read(self) -> dict:
        return json.loads(self.path.read_text()) if self.path.exists() else {"cells": {}}

    def _update(self, change) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path.with_name(self.path.name + ".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            self.data = self._read()
            change(self.data)
            write_json_atomic(self.path, self.data)

    def _same_run(self, cell: dict | None, settings: dict) -> bool:
        return (cell is not None and cell.get("settings") == settings
                and (self.any_code or cell.get("code") == self.code))

    def get(self, key: str, settings: dict) -> dict | None:
        cell = self.data["cells"].get(key)
        return cell if self._same_run(cell, settings) else None

    def find(self, settings: dict) -> tuple[str, dict] | None:
        """The first cell (key, record) of the same run as ``settings``, whatever its key: another
        benchmark's run of the very same training and evaluation (training is deterministic)."""
        return next(((key, cell) for key, cell in self.data["cells"].items() if self._same_run(cell, settings)), None)

    def reusable(self, settings: dict) -> dict | None:
        """The record of :meth:`find`'s cell, without its settings and marked ``reused_from``
        ("<file>|<key>"), for another store to keep as its own cell; None when there is none."""
        same = self.find(settings)
        if same is None:
            return None
        record = {k: v for k, v in same[1].items() if k != "settings"}
        return {**record, "reused_from": f"{self.path.name}|{same[0]}"}

    def checkpoint_dir(self, key: str, settings: dict) -> Path:
        """The folder of cell ``key``'s mid-run checkpoints (``run_cell(checkpoints=...)``), beside this
        store's file: named by the store, the key, the settings and the current code, so a resume
        only ever continues the very same run."""
        identity = json.dumps({"store": self.path.name, "key": key, "settings": settings, "code": self.code},
                              sort_keys=True)
        return self.path.parent / "checkpoints" / f"{self.path.stem}-{hashlib.sha256(identity.encode()).hexdigest()[:16]}"

    def put(self, key: str, settings: dict, record: dict) -> None:
        """Store ``record`` under ``key`` with its settings and ``code``: the current code's fingerprint,
        unless the record brings its own (a :meth:`reusable` cell keeps its producer's)."""
        self._update(lambda data: data["cells"].__setitem__(key, {"code": self.code, **record, "settings": settings}))

    def meta(self, **values) -> None:
        self._update(lambda data: data.update(values))


def fmt(mean: float | None, std: float | None = None, digits: int = 2) -> str:
    if mean is None:
        return "—"
    big = abs(mean) >= 1e4
    m = f"{mean:,.0f}" if big else f"{mean:,.{digits}f}"
    if std is None:
        return m
    return f"{m} ± {std:,.0f}" if big else f"{m} ± {std:,.{digits}f}"
