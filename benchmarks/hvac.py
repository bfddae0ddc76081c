"""HVAC benchmark: surrogate speed, calibration errors and yearly returns vs real Sinergym.

    .venv/bin/python benchmarks/hvac.py [--real] [--out benchmarks/results/hvac.json] [--speed-only]
    .venv/bin/python benchmarks/hvac.py --real-policies DIR [DIR ...]

Reports
* surrogate env steps/s, 1,024 envs vmapped in a jitted scan (``HVAC-1Zone-v0``,
  ``HVAC-5Zone-v0``), next to real Sinergym's steps/s (recorded with
  ``envs/data/record_sinergym.py``; with ``--real`` also measured now through the bridge);
* the calibration errors on held-out weeks (``envs/data/hvac_1zone_calibrated.json``);
* the yearly return of every constant action and of a rule-based controller in both surrogates
  and in real Sinergym (constant actions from the recording; the controller with ``--real``),
  and whether the surrogates rank the constant actions as EnergyPlus does;
* trained NSAC and PPO policies (``--train-years`` simulated years per seed, 2 seeds): their
  greedy yearly return in the surrogate they were trained on; the NSAC policies are written to
  ``benchmarks/results/hvac_policies/<env>_seed<i>.json``, and with ``--real`` the ones trained
  on ``HVAC-1Zone-v0`` also run for a full year in real Sinergym (``Eplus-5zone-hot-discrete-v1``
  has the same observation and action names), next to the best constant action there;
* ``--real-policies DIR ...``: only that last step, for every ``policy_seed*.json`` of each folder
  (e.g. a robustness batch's saved HVAC-1Zone-v0 policies), merged into the existing ``--out``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks.bench_common import OneLineParser, repo_relative
from envs import hvac, hvac_calibrate
from nsac_jax.util.files import file_sha256, write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
REAL_ID = "Eplus-5zone-hot-discrete-v1"


def surrogate_steps_per_second(env_id: str, num_envs: int = 1024, steps: int = 500) -> float:
    """Env steps/s of ``env_id`` with ``num_envs`` envs vmapped, random actions (after compile)."""
    env, params = envs.make(env_id)

    @jax.jit
    def run(key):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, num_envs),
                                                            params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            actions = jax.random.randint(ka, (num_envs,), 0, 10)
            obs, state, r, _, _, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ks, num_envs), state, actions, params)
            return state, r.sum()

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1].sum()

    jax.block_until_ready(run(jax.random.key(0)))
    start = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(1)))
    return num_envs * steps / (time.perf_counter() - start)


def surrogate_year(env, params, policy, key: jax.Array) -> jax.Array:
    """Return of one episode (a simulated year by default) of the surrogate ``env`` under ``policy``
    (``obs [D] -> action``), the weather noise drawn from ``key``; traceable (jit/vmap it). -> ()"""
    obs, state = env.reset(key, params)

    def body(carry, k):
        obs, state, total = carry
        obs, state, r, _, _ = env.step_env(k, state, policy(obs), params)
        return (obs, state, total + r), None

    keys = jax.random.split(key, params.max_steps_in_episode)
    return jax.lax.scan(body, (obs, state, jnp.float32(0.0)), keys)[0][2]


def yearly_returns(env_id: str, key: jax.Array) -> dict[str, object]:
    """Yearly return of each constant action and of :func:`envs.hvac.rule_based_controller` in a surrogate."""
    env, params = envs.make(env_id)
    names = envs.spec(env_id).feature_names
    constants = jax.jit(jax.vmap(lambda a: surrogate_year(env, params, lambda obs: a, key)))(jnp.arange(10))
    rbc = jax.jit(lambda: surrogate_year(env, params, lambda obs: hvac.rule_based_controller(obs, names), key))()
    return {"constant": np.asarray(constants).round(1).tolist(), "rule_based": float(rbc)}


class RealYears:
    """Simulated years in real Sinergym (``REAL_ID``) via the bridge, of a family of policies
    ``policy(obs [D], feature names, argument) -> action`` (traceable) that differ only in ``argument``
    (a pytree of arrays of fixed shapes, e.g. an int table ``[12, B]``). One EnergyPlus worker and one
    compiled year serve every call, started at the first; each call resets the episode with the same
    key, so a year depends on the argument only. Use as a context manager, which closes the worker."""

    def __init__(self, policy):
        self.policy, self.env, self._run, self.steps = policy, None, None, 0

    def _start(self) -> None:
        self.env, params = envs.make(f"sinergym:{REAL_ID}")
        env, steps, policy = self.env, params.max_steps_in_episode, self.policy
        names = envs.spec(f"sinergym:{REAL_ID}").feature_names

        @jax.jit
        def run(key, argument):
            obs, state = env.reset(key)

            def body(carry, k):
                obs, state, total = carry
                obs, state, r, _, _, _ = env.step(k, state, policy(obs, names, argument))
                return (obs, state, total + r), None

            return jax.lax.scan(body, (obs, state, jnp.float32(0.0)), jax.random.split(key, steps))[0][2]

        self.steps, self._run = steps, run

    def __call__(self, argument=None) -> tuple[float, float]:
        """(yearly return, steps/s) of one simulated year of ``policy`` with ``argument``; the first call's
        steps/s includes compiling the year (the worker starts before the timing)."""
        if self._run is None:
            self._start()
        start = time.perf_counter()
        total = float(self._run(jax.random.key(0), argument))
        return total, self.steps / (time.perf_counter() - start)

    def __enter__(self) -> "RealYears":
        return self

    def __exit__(self, *exc) -> None:
        if self.env is not None:
            self.env.close()
        self.env, self._run = None, None


def real_year(policy) -> tuple[float, float]:
    """(yearly return, steps/s) of ``policy`` (``obs [D], feature names -> action``, traceable) in real
    Sinergym (``REAL_ID``) via the bridge: one simulated year in one EnergyPlus worker."""
    with RealYears(lambda obs, names, _: policy(obs, names)) as year:
        return year()


def real_rule_based_return() -> tuple[float, float]:
    """(yearly return, steps/s) of :func:`envs.hvac.rule_based_controller` in real Sinergym via the bridge."""
    return real_year(hvac.rule_based_controller)


def trained_policy_returns(env_id: str, algo: str, seeds: int = 2, years: float = 20.0) -> dict:
    """Greedy yearly return (one full year per seed, mean over ``seeds``) of ``algo`` ("nsac" or
    "ppo") trained on ``env_id`` for ``years`` simulated years per seed, with its wall time; NSAC
    also gives its ``policies`` (``nsac-policy/1`` dicts, one per seed)."""
    from nsac_jax.running.learners import ALGOS
    from nsac_jax.running.runner import evaluate_states, run_training

    values = {"env": env_id}
    values["total_steps"] = int(years * 35_040)
    config = ALGOS[algo].config_cls.from_dict(values)
    start = time.perf_counter()
    outcome = run_training(config, seeds, 0, log=lambda m: print(f"[{algo} {env_id}] {m}", flush=True), algo=algo)
    returns = evaluate_states(outcome.trainer, outcome.state, 0, 1)[:, 0]
    result = {"return_mean": float(returns.mean()), "return_per_seed": [float(r) for r in returns],
              "years_per_seed": years, "seeds": seeds, "wall_seconds": time.perf_counter() - start}
    if algo == "nsac":
        result["policies"] = [outcome.trainer.policy_json(jax.tree.map(lambda x: x[i], outcome.state))
                              for i in range(seeds)]
    return result


def real_policy_return(policy_file: Path) -> float:
    """Yearly return in real Sinergym of one surrogate-trained policy file (one greedy year)."""
    from nsac_jax.policies.policy import RulePolicy
    from nsac_jax.running.runner import evaluate_policy_file

    return evaluate_policy_file(RulePolicy.load(policy_file), f"sinergym:{REAL_ID}", 1, 0)["return_mean"]


def real_policy_returns(policy_files: list[Path]) -> list[float]:
    """Yearly return in real Sinergym of each surrogate-trained policy file (one year each)."""
    return [real_policy_return(f) for f in policy_files]


def evaluate_policy_folders(path: Path, folders: list[Path]) -> None:
    """One real-Sinergym year for every ``policy_seed*.json`` of each folder in ``folders``, into
    ``path``'s ``real.policy_folders[<folder>]``: per file its return and a hash of its content,
    written after each year (a rerun skips files whose stored hash matches), then the folder's
    mean, worst and best, next to the best constant action and the rule-based controller."""
    result = json.loads(path.read_text())
    real = result["real"]
    best_constant = float(max(real["constant"]))
    stored = real.setdefault("policy_folders", {})
    for folder in folders:
        files = sorted(folder.glob("policy_seed*.json"), key=lambda f: int(f.stem.removeprefix("policy_seed")))
        if not files:
            raise SystemExit(f"--real-policies: no policy_seed*.json in {folder}")
        name = repo_relative(folder)
        entry = stored.setdefault(name, {"files": {}})
        for f in files:
            digest = file_sha256(f)
            if entry["files"].get(f.name, {}).get("sha256") == digest:
                continue
            start = time.perf_counter()
            entry["files"][f.name] = {"return": real_policy_return(f), "sha256": digest,
                                      "wall_seconds": round(time.perf_counter() - start, 1)}
            print(f"{name}/{f.name}: {entry['files'][f.name]['return']:.1f} in real EnergyPlus "
                  f"({entry['files'][f.name]['wall_seconds']} s)", flush=True)
            write_json_atomic(path, result)
        returns = [entry["files"][f.name]["return"] for f in files]
        entry.update(policies=len(returns), return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
                     return_worst=float(min(returns)), return_best=float(max(returns)), best_constant=best_constant,
                     rule_based=real.get("rule_based"),
                     every_policy_beats_best_constant=bool(min(returns) > best_constant))
        print(f"{name}: {entry['return_mean']:.1f} +- {entry['return_std']:.1f} (worst {entry['return_worst']:.1f}, "
              f"best {entry['return_best']:.1f}); best constant {best_constant:.1f}, RBC {real.get('rule_based')}",
              flush=True)
        write_json_atomic(path, result)


def same_ranking(a: list[float], b: list[float]) -> bool:
    """Whether the two return lists order the actions identically."""
    return list(np.argsort(a)) == list(np.argsort(b))


def update_speeds(path: Path) -> None:
    """Measure both surrogates' steps/s again and write them into the result file ``path``."""
    result = json.loads(path.read_text())
    real = result["real_sinergym_steps_per_second_recorded"]
    for env_id in ("HVAC-1Zone-v0", "HVAC-5Zone-v0"):
        speed = surrogate_steps_per_second(env_id)
        result.setdefault(env_id, {}).update(steps_per_second_1024_envs=round(speed),
                                             speedup_vs_real=round(speed / real))
        print(f"{env_id}: {speed:,.0f} env steps/s with 1,024 envs, {speed / real:,.0f}x real Sinergym", flush=True)
    write_json_atomic(path, result)


def main() -> None:
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real", action="store_true",
                        help="also run real Sinergym through the bridge (a year, ~1 min)")
    parser.add_argument("--train-years", type=float, default=20.0,
                        help="simulated years of NSAC/PPO training per seed (0 skips training)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/hvac.json")
    parser.add_argument("--speed-only", action="store_true",
                        help="measure only the surrogates' steps/s again, into the existing --out file "
                             "(its other figures, e.g. a --real run's, are kept)")
    parser.add_argument("--real-policies", type=Path, nargs="+", metavar="DIR",
                        help="only run every policy_seed*.json of each DIR for a year in real EnergyPlus, into "
                             "the existing --out file's real.policy_folders (resumable; ~1-2 min per policy)")
    args = parser.parse_args()
    if args.real_policies:
        if not args.out.exists():
            parser.error(f"--real-policies: no result file {args.out} to update (run without it first)")
        missing = [str(d) for d in args.real_policies if not d.is_dir()]
        if missing:
            parser.error(f"--real-policies: not a folder: {', '.join(missing)}")
        evaluate_policy_folders(args.out, args.real_policies)
        return
    if args.speed_only:
        if not args.out.exists():
            parser.error(f"--speed-only: no result file {args.out} to update (run without --speed-only first)")
        update_speeds(args.out)
        return
    recording = np.load(hvac_calibrate.TRACE)
    calibration = json.loads(hvac.CALIBRATED_1ZONE.read_text())["report"]
    real_constant = hvac_calibrate.real_returns().round(1).tolist()
    result: dict[str, object] = {
        "jax_version": jax.__version__, "devices": [str(d) for d in jax.devices()],
        "real_sinergym_steps_per_second_recorded": float(np.median(
            recording["steps_per_second"])),
        "calibration_held_out": calibration["held_out"],
        "real": {"constant": real_constant, "uniform_random": float(
            recording["random_rewards"].sum())},
    }
    policy_dir = args.out.parent / "hvac_policies"
    policy_files: dict[str, list[Path]] = {}
    for env_id in ("HVAC-1Zone-v0", "HVAC-5Zone-v0"):
        speed = surrogate_steps_per_second(env_id)
        returns = yearly_returns(env_id, jax.random.key(0))
        result[env_id] = {
            "steps_per_second_1024_envs": round(speed),
            "speedup_vs_real": round(speed / result["real_sinergym_steps_per_second_recorded"]),
            **returns,
            "best_constant": int(np.argmax(returns["constant"])),
            "same_ranking_as_real": same_ranking(returns["constant"], real_constant),
            **({algo: trained_policy_returns(env_id, algo, years=args.train_years) for algo in ("nsac", "ppo")}
               if args.train_years > 0 else {}),
        }
        if "nsac" in result[env_id]:
            for i, policy in enumerate(result[env_id]["nsac"].pop("policies")):
                path = policy_dir / f"{env_id}_seed{i}.json"
                write_json_atomic(path, policy)
                policy_files.setdefault(env_id, []).append(path)
        print(env_id, json.dumps(result[env_id]), flush=True)
    result["HVAC-1Zone-v0"]["replay_constant"] = calibration["returns_replay"]
    if args.real:
        total, speed = real_rule_based_return()
        result["real"].update(rule_based=total, bridge_steps_per_second=speed)
        if "HVAC-1Zone-v0" in policy_files:
            real = real_policy_returns(policy_files["HVAC-1Zone-v0"])
            result["real"]["nsac_trained_on_HVAC-1Zone-v0"] = {
                "return_per_seed": real, "return_mean": float(np.mean(real)),
                "best_constant": float(max(real_constant)),
                "beats_best_constant": bool(np.mean(real) > max(real_constant)),
            }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if not k.startswith("HVAC")}, indent=1))


if __name__ == "__main__":
    main()
