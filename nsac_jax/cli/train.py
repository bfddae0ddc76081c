"""``nsac train``: argparse -> config (the env's per-env defaults, then ``--config`` TOML, then
the flags; or the saved run for ``--resume``) -> the run driver (:mod:`nsac_jax.running.runner`),
which trains, evaluates and writes the output files."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import jax

import envs
from nsac_jax.running import sharding
from nsac_jax.running.learners import ALGOS
from nsac_jax.running.runner import RunSettings, TrainingStopped, train_and_write
from nsac_jax.util.errors import UsageError
from nsac_jax.util.files import write_json_atomic
from nsac_jax.util.seeds import check_seed
from nsac_jax.util.tomlfile import read_toml

CONFIG_FLAGS = {  # nsac train flag -> (config field, what it sets)
    "--total-steps": ("total_steps", "env steps per seed"),
    "--rules": ("num_rules", "rules per action"),
    "--max-conditions": ("max_conditions", "conditions per rule"),
    "--num-envs": ("num_envs", "parallel envs per seed"),
    "--rollout-steps": ("rollout_steps", "steps per env per update"),
    "--warm-start-steps": ("warm_start_steps", "env steps of neural A2C warm start"),
    "--critic-warmup-steps": ("critic_warmup_steps", "env steps in which only the critic learns, the starting "
                              "rule actor fixed (e.g. with --init-policy)"),
}
FLAG_FIELDS = {**{flag[2:].replace("-", "_"): field for flag, (field, _) in CONFIG_FLAGS.items()},
               "rule_basis": "rule_basis", "action_mask": "action_mask", "init_policy": "init_policy"}  # args name -> config field


def resolve_config(args):
    """Preset of the env, then the TOML file, then the flags, into the ``--algo``'s config class;
    validated (UsageError on bad input)."""
    if args.algo not in ALGOS:
        raise UsageError(f"--algo: unknown learner {args.algo!r}; available: {', '.join(ALGOS)}")
    config_cls = ALGOS[args.algo].config_cls
    if not envs.is_known(args.env):
        raise UsageError(f"--env: {envs.unknown_message(args.env)}")
    values = {"env": args.env}
    if args.config:
        values.update(read_toml(args.config, "--config"))
    known = {f.name for f in dataclasses.fields(config_cls)}
    for flag, field in FLAG_FIELDS.items():
        if getattr(args, flag) is not None:
            if field not in known:
                raise UsageError(f"--{flag.replace('_', '-')}: not a setting of --algo {args.algo}")
            values[field] = getattr(args, flag)
    try:
        config = config_cls.from_dict(values)
        config.validate(envs.spec(config.env))
    except ValueError as e:
        raise UsageError(f"nsac train: {e}") from None
    return config


RUN_FIELDS = ("algo", "seeds", "seed", "eval_episodes", "checkpoint_every")


def _resume_settings(args) -> tuple[object, dict]:
    """Config and run settings saved in ``--resume DIR``; refuses flags that contradict them."""
    folder = Path(args.resume)
    try:
        saved = json.loads((folder / "config.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise UsageError(f"--resume: cannot read {folder / 'config.json'} ({e})") from None
    run = {k: saved.pop(k) for k in RUN_FIELDS if k in saved}
    try:
        check_seed(run.get("seed", 0))
    except ValueError as e:
        raise UsageError(f"--resume: {folder / 'config.json'}: {e}") from None
    algo = run.get("algo", "nsac")
    if algo not in ALGOS:
        raise UsageError(f"--resume: {folder / 'config.json'} names an unknown algo {algo!r}")
    try:
        config = ALGOS[algo].config_cls.from_dict(saved)
    except ValueError as e:
        raise UsageError(f"--resume: {folder / 'config.json'}: {e}") from None
    requested = {}
    for flag in args.explicit_flags:
        name = flag[2:].replace("-", "_")
        if name in ("resume", "out", "keep_workspaces", "max_restarts", "tensorboard"):
            continue
        field = FLAG_FIELDS.get(name, name)
        requested[field] = getattr(args, name)
    if args.config:
        requested.update(read_toml(args.config, "--config"))
    requested.pop("config", None)
    current = {**config.to_dict(full=True), **run}
    differing = [k for k, v in requested.items() if k in current and current[k] != (list(v) if isinstance(v, tuple) else v)]
    unknown = [k for k in requested if k not in current and k != "devices"]
    if differing or unknown:
        names = ", ".join(f"{k} (saved {current.get(k)!r}, given {requested[k]!r})" for k in differing) + ", ".join(unknown)
        raise UsageError(f"--resume: the run in {folder} has a different config: {names}")
    if args.out != "runs/latest" and Path(args.out).resolve() != folder.resolve():
        raise UsageError(f"--out: a resumed run writes into its own folder {folder}; drop --out or pass --out {folder}")
    return config, {**{"algo": "nsac", "seeds": 1, "seed": 0, "eval_episodes": 100, "checkpoint_every": 0}, **run}


def cmd_train(args) -> None:
    sharding.initialize_distributed()
    main = jax.process_index() == 0
    if args.devices is not None and args.devices > len(jax.local_devices()):
        raise UsageError(f"--devices: expected at most {len(jax.local_devices())} (local devices), got {args.devices}")
    if args.resume:
        config, run = _resume_settings(args)
        out = Path(args.resume)
    else:
        config = resolve_config(args)
        run = {"algo": args.algo, "seeds": args.seeds, "seed": args.seed, "eval_episodes": args.eval_episodes,
               "checkpoint_every": args.checkpoint_every}
        out = Path(args.out)
        if any((out / "checkpoints").glob("ckpt_*.json")):
            raise UsageError(f"--out: {out} already holds checkpoints of a run; continue it with --resume {out} or choose another --out")
        if main:
            write_json_atomic(out / "config.json", {**run, **config.to_dict()})
    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    try:
        train_and_write(config, RunSettings(**run), out, resume=bool(args.resume), devices=args.devices, log=log,
                        interactive=sys.stderr.isatty(),
                        tensorboard=Path(args.tensorboard) if args.tensorboard else None)
    except TrainingStopped as e:
        log(f"nsac train: {e}")
        raise SystemExit(e.exit_code) from None
