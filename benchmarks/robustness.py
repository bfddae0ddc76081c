"""Robustness of NSAC over seeds: two independent batches of 10 seeds per env, judged by the worst seed.

A user trains with one or two seeds of their own, so what they get is the distribution over seeds.
Each cell trains 10 vmapped seeds from base seed 0 (seed indices 0-9) or 100 (100-109), exactly as
``nsac train --seed B --seeds 10`` does (``run_training(config, 10, B)``), at the env's preset
budget (Blackjack and HVAC: the Table 1 budgets), with greedy evaluation as Table 1 (100 episodes
per seed; HVAC 5 one-year episodes; Blackjack the exact expected return of the greedy policy).
Each batch reports its mean, worst seed, 10th percentile (linear interpolation) and the number of
seeds below the worst-seed bound; ``robustness.png`` draws every seed.

Targets (issue 21), on both batches: CartPole-v1 worst >= 475 and mean >= 495; Acrobot-v1 worst
>= -90 and mean >= -85; MountainCar-v0 every seed reaches the flag (worst >= -130) and mean >= -110;
Blackjack-v1 every seed within 0.01 of the optimum; no Table 1 mean worse (HVAC: compare with
``table1.md``). On the HVAC surrogates each batch is also judged against fixed controllers on the
very episodes its seeds were evaluated on (:func:`controller_returns`: the rule-based controller
and the best of the 10 constant actions, per seed), since the weather noise of an evaluation year
depends on its key; ``--controllers`` measures them for the batches given and trains nothing.

``--variant`` names a set of config overrides (:data:`VARIANTS`; "baseline" is today's defaults),
so a mechanism is measured on the same batches. Results go to ``results/robustness.json`` (a
resumable store: a cell with the same settings is not recomputed), ``robustness.md`` and the
per-update diagnostics of every seed to ``results/robustness/<variant>/<env>/seed<B>/curves.csv``, beside
each seed's policy file ``policy_seed<i>.json``
(``--diagnose`` summarises them per seed into ``robustness_diagnostics.md`` and trains nothing). Run it with
``PYTHONPATH=.`` from a worktree whose package is not the installed one.

    python benchmarks/robustness.py --envs MountainCar-v0 [--batches 0 100] [--variant baseline]
    python benchmarks/robustness.py --report-only
"""

from __future__ import annotations

import argparse
import csv
import io
import sys

import jax
import jax.numpy as jnp
import numpy as np
from bench_common import RESULTS, Store, add_any_code_flag, batch_settings, fmt, make_config, run_cell
from table1 import BUDGETS

import envs
from envs import blackjack, hvac
from nsac_jax.learning.evaluate import episode_limit, evaluate
from nsac_jax.running.runner import evaluation_keys, seed_keys
from nsac_jax.util.files import write_bytes_atomic, write_text_atomic

ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "Blackjack-v1", "HVAC-1Zone-v0", "HVAC-5Zone-v0")
# (mean target, worst-seed bound); Blackjack's come from its exact optimum.
TARGETS = {"CartPole-v1": (495.0, 475.0), "Acrobot-v1": (-85.0, -90.0), "MountainCar-v0": (-110.0, -130.0)}
BOUNDED = {"max_kl": 0.01, "max_kl_refit": True}  # every actor step within a batch KL of 0.01
RBC_START = {"init_policy": "benchmarks/results/hvac_policies/{env}_rbc.json", **BOUNDED}
CALENDAR_AND_OUTDOOR = ("month", "day_of_month", "hour", "outdoor_temperature")
# the rules test only those features (the critic still sees every one)
ON_CALENDAR = {"actor_exclude": lambda env_id: not_read(env_id, CALENDAR_AND_OUTDOOR)}
# one set of rules for every action on those features, with an intercept, every step KL-bounded
SHARED_ON_CALENDAR = {"rule_basis": "shared", "intercept": True, **BOUNDED, **ON_CALENDAR}
VARIANTS: dict[str, dict] = {
    "baseline": {},
    # PPO's adaptive KL coefficient (target 0.01, PPO's d_targ), starting from the fixed 5
    "adaptive_kl": {"kl_target": 0.01},
    # count bonus on a 0.01-wide grid of the raw observation (MountainCar: 180 position x 14
    # velocity cells); 0.5 / sqrt(n) against the -1 step reward. Measured here, then made
    # MountainCar's preset: its "baseline" cells in the store predate that (their config says so)
    "count_bonus": {"count_bonus": 0.5, "count_bin": 0.01},
    # a replacement is kept only if the batch's KL to the rollout policy is at most 0.01 (TRPO's
    # usual step bound): one swapped rule cannot undo a good policy. Measured here, then made
    # CartPole's preset: its "baseline" cells in the store predate that (their config says so)
    "max_kl": {"max_kl": 0.01},
    # the same bound looser: CartPole's one collapse (seed 102) followed a replacement of KL 0.042
    "max_kl_0.03": {"max_kl": 0.03},
    # the bound on every step: refits and growth backtracked into KL <= 0.01 too (with it on,
    # CartPole's largest per-update KLs, 0.10-0.56, came from refits)
    "max_kl_refit": BOUNDED,
    # the same with a looser bound: on Acrobot max_kl_refit meets both batches' targets but its
    # seeds 0-9 mean (-83.86) is below the unbounded -81.96
    "max_kl_refit_0.02": {"max_kl": 0.02, "max_kl_refit": True},
    # HVAC: start the rule actor from the rule-based controller fitted by supervised OGB on the
    # calendar features it reads (5 rules, 19 parameters, its action on 100% of a year's states:
    # `nsac imitate --env ENV --controller rbc --rules 2 --max-states 2048 --features
    # month,day_of_month,hour --out benchmarks/results/hvac_policies/ENV_rbc.json`), each step within
    # a KL of 0.01; "{env}" is the cell's env. Run with --total-steps: the 3-seed screen drifted
    # away from the RBC with more years (hvac_start_ablation.md)
    "rbc_start": RBC_START,
    # the same with 2 rules per action, so that the fine-tuned policy stays about the RBC's size
    # (rbc_start fills all 12 slots per action: 380 parameters on the 5-zone surrogate)
    "rbc_start_k2": {**RBC_START, "num_rules": 2},
    "rbc_start_k4": {**RBC_START, "num_rules": 4},
    # growth into the free slots only: no RBC rule can be swapped out
    "rbc_start_k4_grow": {**RBC_START, "num_rules": 4, "replacement": False},
    # the HVAC ablation's third start (issue 15), beside rbc_start and max_kl_refit (from no
    # rules) at the same budget and bound: the neural warm start (the paper's Appendix E), 8,192
    # env steps of A2C training the critic (8 of a year's 34 updates), then the rules from empty
    "warm_start_kl": {"warm_start_steps": 8192, **BOUNDED},
    # small learned HVAC policies (compact-policy issue), from no rules, each step within a KL of
    # 0.01: unbounded, shared K = 4 collapsed on both surrogates (rule_count.json, 10 seeds:
    # 1-zone -6,756, 5-zone -30,690), since with few slots nearly every change is a replacement
    "k2_kl": {"num_rules": 2, **BOUNDED},
    "shared_k6_kl": {"rule_basis": "shared", "num_rules": 6, **BOUNDED},
    # the same budget with rules on what a building operator's schedule reads: the calendar and
    # the outdoor temperature. A 4-seed screen of 2 rules per action on every feature conditioned
    # on wind speed, solar radiation and the previous setpoint and demand rate (greedy -10,540,
    # stochastic -4,635)
    "k2_calendar": {"num_rules": 2, **BOUNDED, **ON_CALENDAR},
    # the same without the KL bound: on exogenous features a greedy policy cannot lock itself into
    # a state of its own making (the collapses above conditioned on the previous setpoint)
    "k2_calendar_free": {"num_rules": 2, **ON_CALENDAR},
    # one set of 4 rules for all actions on those features: the RBC's shape (a default setpoint
    # and a seasonal one) is 2 shared rules
    "shared_k4_calendar": {"rule_basis": "shared", "num_rules": 4, **BOUNDED, **ON_CALENDAR},
    # with an intercept (slot 0 "always", never replaced): in those two batches the greedy policy
    # met ties, taken as action 0 (heat 12 / cool 30, the coldest), on up to 61% of its states
    # where no rule held; the intercept is one of the K slots, so K = 3 is 2 learned rules
    "k3_calendar_intercept": {"num_rules": 3, "intercept": True, **BOUNDED, **ON_CALENDAR},
    "shared_k5_calendar_intercept": {**SHARED_ON_CALENDAR, "num_rules": 5},
    # two more shared rules: K = 5 missed Table 1's cells by 20.5 (1-zone) and 18.1 (5-zone)
    "shared_k7_calendar_intercept": {**SHARED_ON_CALENDAR, "num_rules": 7},
    # K = 5 with the critic seeing the time of year cyclically (sin/cos of hour, day and month;
    # the rules still test the raw features), and K = 6 without it
    "shared_k5_calendar_intercept_cyclic": {**SHARED_ON_CALENDAR, "num_rules": 5, "critic_cyclic_time": True},
    "shared_k6_calendar_intercept": {**SHARED_ON_CALENDAR, "num_rules": 6},
    # the presets with that critic input
    "critic_cyclic": {"critic_cyclic_time": True},
}


def not_read(env_id: str, read: tuple[str, ...]) -> tuple[str, ...]:
    """The env's features other than ``read``: an ``actor_exclude`` that leaves the rules only those."""
    return tuple(name for name in envs.spec(env_id).feature_names if name not in read)


BATCHES = (0, 100)
SEEDS = 10
HVAC_EPISODES = 5  # one-year greedy episodes per seed, as Table 1


def variant_overrides(variant: str, env_id: str) -> dict:
    """The config overrides of ``variant`` for ``env_id`` (``{env}`` in a string value is the env; a
    callable value is called with the env)."""
    def resolve(v):
        return v.format(env=env_id) if isinstance(v, str) else v(env_id) if callable(v) else v
    return {k: resolve(v) for k, v in VARIANTS[variant].items()}


def targets(env_id: str) -> tuple[float | None, float | None]:
    if env_id == "Blackjack-v1":
        optimum = blackjack.optimal_policy_value(envs.make(env_id)[1])[0]
        return None, optimum - 0.01
    return TARGETS.get(env_id, (None, None))


def summary(per_seed: list[float], env_id: str) -> dict:
    """Mean, worst seed, 10th percentile and seeds below the worst-seed bound of one batch; ``met``
    is None for an env without targets (HVAC: judged against Table 1 and the controllers)."""
    values = np.asarray(per_seed)
    mean_target, bound = targets(env_id)
    below = None if bound is None else int(np.sum(values < bound))
    met = None if mean_target is None and bound is None else bool(
        (mean_target is None or values.mean() >= mean_target) and (bound is None or below == 0))
    return {"mean": float(values.mean()), "worst": float(values.min()), "p10": float(np.percentile(values, 10)),
            "below_bound": below, "mean_target": mean_target, "bound": bound, "met": met}


def controller_returns(env_id: str, base: int, episodes: int) -> dict:
    """Greedy return per seed of the rule-based controller and of each constant action on the
    evaluation episodes of batch ``base`` (the keys :func:`bench_common.run_cell` evaluates its
    seeds on) -> {"rule_based": [SEEDS], "constant": [A][SEEDS], "best_constant": index}.
    Controller c < A is the constant action c, c = A the rule-based controller: one compiled
    evaluation vmapped over [A + 1] controllers x [SEEDS] keys."""
    env, params = envs.make(env_id)[:2]
    names = envs.spec(env_id).feature_names
    num_actions = env.num_actions
    limit = episode_limit(params)

    def controller_return(c, key):
        def act(obs, mask):
            return jnp.where(c == num_actions, hvac.rule_based_controller(obs, names), c).astype(jnp.int32)

        return jnp.mean(evaluate(key, env, params, act, episodes, limit))

    keys = evaluation_keys(seed_keys(base, SEEDS))
    returns = np.asarray(jax.jit(jax.vmap(jax.vmap(controller_return, in_axes=(None, 0)), in_axes=(0, None)))(
        jnp.arange(num_actions + 1), keys))  # [A + 1, SEEDS]
    constants = returns[:num_actions]
    return {"rule_based": returns[num_actions].tolist(), "constant": constants.tolist(),
            "best_constant": int(np.argmax(constants.mean(axis=1)))}


def trained_cells(store: Store) -> dict:
    """The store's trained batches (``VARIANT|ENV|BASE``), without the ``controllers|...`` cells."""
    return {key: cell for key, cell in store.data["cells"].items() if not key.startswith("controllers|")}


def controllers_markdown(store: Store) -> list[str]:
    rows = [(key, cell) for key, cell in sorted(store.data["cells"].items()) if key.startswith("controllers|")]
    if not rows:
        return []
    lines = ["", "## HVAC: fixed controllers on the same evaluation episodes", "",
             "Per seed of a batch, the controller's mean return over the episodes that seed's trained policy was "
             "evaluated on (same keys, same weather noise).", "",
             "| env | batch (seeds) | rule-based controller: mean (worst) | best constant action: mean (worst) |",
             "| --- | --- | --- | --- |"]
    for key, cell in rows:
        _, env_id, base = key.split("|")
        rbc, best = np.asarray(cell["rule_based"]), np.asarray(cell["constant"][cell["best_constant"]])
        lines.append(f"| {env_id} | {base}-{int(base) + SEEDS - 1} | {fmt(rbc.mean(), None, 0)} ({fmt(rbc.min(), None, 0)}) | "
                     f"action {cell['best_constant']}: {fmt(best.mean(), None, 0)} ({fmt(best.min(), None, 0)}) |")
    return lines


def markdown(store: Store) -> str:
    lines = ["# NSAC robustness over seeds (two batches of 10 seeds per env)", "",
             "Greedy return per seed; worst = the lowest seed, p10 = 10th percentile, below = seeds under the "
             "worst-seed bound. Generated by `benchmarks/robustness.py`.", "",
             "| variant | env | batch (seeds) | mean | worst | p10 | below bound | targets (mean, worst) | met | per seed | wall s |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key, cell in sorted(trained_cells(store).items()):
        variant, env_id, base = key.split("|")
        s = summary(cell["return_per_seed"], env_id)
        digits = 3 if env_id == "Blackjack-v1" else 1
        goal = f"{fmt(s['mean_target'], None, digits)}, {fmt(s['bound'], None, digits)}"
        seeds = ", ".join(fmt(v, None, digits) for v in cell["return_per_seed"])
        lines.append(f"| {variant} | {env_id} | {base}-{int(base) + cell['seeds'] - 1} | {fmt(s['mean'], None, digits + 1)} | "
                     f"{fmt(s['worst'], None, digits)} | {fmt(s['p10'], None, digits)} | {s['below_bound'] if s['bound'] is not None else '—'} | "
                     f"{goal} | {'—' if s['met'] is None else 'yes' if s['met'] else 'no'} | {seeds} | {cell['wall_seconds']:.0f} |")
    return "\n".join(lines + controllers_markdown(store)) + "\n"


def plot(store: Store) -> bytes:
    """One panel per env: every seed's greedy return per (variant, batch), with the bounds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = trained_cells(store)
    env_ids = [e for e in ENVS if any(k.split("|")[1] == e for k in cells)]
    fig, axes = plt.subplots(1, len(env_ids), figsize=(3.6 * len(env_ids), 3.8), dpi=100, squeeze=False)
    for ax, env_id in zip(axes[0], env_ids):
        keys = sorted(k for k in cells if k.split("|")[1] == env_id)
        for i, key in enumerate(keys):
            values = np.asarray(cells[key]["return_per_seed"])
            jitter = np.linspace(-0.15, 0.15, len(values))
            ax.scatter(i + jitter, values, s=14)
            ax.hlines(values.mean(), i - 0.3, i + 0.3, color="k", lw=1)
        mean_target, bound = targets(env_id)
        for value, style in ((mean_target, "--"), (bound, ":")):
            if value is not None:
                ax.axhline(value, color="r", ls=style, lw=0.8)
        ax.set_xticks(range(len(keys)), [f"{k.split('|')[0]}\nseed {k.split('|')[2]}" for k in keys], fontsize=7)
        ax.set_title(env_id, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("greedy return per seed (bar: mean)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def diagnose(store: Store, key: str) -> str:
    """Per-seed diagnostics of one cell from its curves.csv: first update whose training return
    rises above the curve's floor (MountainCar: the first flag), entropy at the start, its minimum
    before that rise, at the rise and at the end, the largest KL, the replacement acceptance rate,
    and the training return's largest drop from its running best in the last half."""
    variant, env_id, base = key.split("|")
    path = RESULTS / "robustness" / variant / env_id / f"seed{base}" / "curves.csv"
    rows = list(csv.DictReader(path.open()))
    greedy = store.data["cells"][key]["return_per_seed"]
    lines = [f"## {key}", "", "| seed | greedy | first rise (update) | entropy start | min before rise | at rise | end | "
             "max kl (update) | replacements accepted | last-half drop from best |", "|" + " --- |" * 10]
    for seed in range(len(greedy)):
        r = [row for row in rows if int(row["seed"]) == seed]
        ret = np.array([float(x["return_mean"]) if x["return_mean"] else np.nan for x in r])
        ent, kl = np.array([float(x["entropy"]) for x in r]), np.array([float(x["kl"]) for x in r])
        acc = np.mean([float(x["replacement_accepted"]) for x in r])
        # no finished training episode at all (e.g. a one-year HVAC run): no rise and no drop to report
        risen = np.flatnonzero(ret > np.nanmin(ret) + 1.0) if np.isfinite(ret).any() else []
        rise = int(risen[0]) if len(risen) else None
        before = ent[: rise + 1] if rise is not None else ent
        half = ret[len(ret) // 2:]
        half = half[np.isfinite(half)]
        drop = f"{np.max(np.maximum.accumulate(half) - half):.1f}" if half.size else "—"
        first = str(rise + 1) if rise is not None else ("never" if np.isfinite(ret).any() else "no episode ended")
        at_rise = f"{ent[rise]:.3f}" if rise is not None else "—"
        lines.append(f"| {int(base) + seed} | {greedy[seed]:.2f} | {first} | {ent[0]:.3f} | {before.min():.3f} | {at_rise} | "
                     f"{ent[-1]:.3f} | {kl.max():.4f} ({int(kl.argmax()) + 1}) | {acc:.2f} | {drop} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENVS), help="envs (default: all)")
    parser.add_argument("--batches", nargs="+", type=int, default=list(BATCHES), help="base seeds (default 0 100)")
    parser.add_argument("--variant", default="baseline", help=f"config overrides, one of {', '.join(VARIANTS)}")
    parser.add_argument("--episodes", type=int, default=100, help="greedy episodes per seed (HVAC: 5)")
    parser.add_argument("--total-steps", type=int, default=None,
                        help="a reduced budget for screening (cells labelled VARIANT@STEPS; default: the presets)")
    parser.add_argument("--report-only", action="store_true", help="rewrite the markdown and picture, train nothing")
    parser.add_argument("--controllers", action="store_true",
                        help="HVAC envs: measure the fixed controllers on the batches' evaluation episodes; trains nothing")
    parser.add_argument("--diagnose", nargs="+", metavar="CELL", default=[],
                        help="print the per-seed diagnostics of cells VARIANT|ENV|BASE (from their curves.csv); "
                             "trains nothing")
    add_any_code_flag(parser)
    args = parser.parse_args(argv)
    unknown = [e for e in args.envs if e not in ENVS]
    if unknown or args.variant not in VARIANTS:
        print(f"robustness.py: unknown {unknown or args.variant!r}; envs: {', '.join(ENVS)}; variants: {', '.join(VARIANTS)}",
              file=sys.stderr)
        return 2
    store = Store(RESULTS / "robustness.json", args.any_code)
    for env_id in args.envs if args.controllers else []:
        for base in args.batches:
            key, settings = f"controllers|{env_id}|{base}", {"seeds": SEEDS, "base_seed": base, "episodes": HVAC_EPISODES}
            if env_id.startswith("HVAC") and not store.get(key, settings):
                store.put(key, settings, controller_returns(env_id, base, HVAC_EPISODES))
                print(f"[{key}] measured", flush=True)
    configs = {}
    for env_id in [] if args.report_only or args.diagnose or args.controllers else args.envs:
        try:  # every env's config before any training: a bad one stops the run before hours are spent
            configs[env_id] = make_config("nsac", env_id, args.total_steps or BUDGETS[env_id],
                                          **variant_overrides(args.variant, env_id))
        except ValueError as e:  # e.g. a variant's init_policy path, relative to the repository root
            print(f"robustness.py: variant {args.variant!r} on {env_id}: {e}", file=sys.stderr)
            return 2
    for env_id, config in configs.items():
        episodes = HVAC_EPISODES if env_id.startswith("HVAC") else args.episodes
        label = args.variant + (f"@{args.total_steps}" if args.total_steps else "")
        for base in args.batches:
            key = f"{label}|{env_id}|{base}"
            settings = batch_settings(SEEDS, base, episodes, config)
            if store.get(key, settings):
                print(f"[{key}] done already, skipped", flush=True)
                continue
            record = run_cell("nsac", config, SEEDS, episodes, lambda m, k=key: print(f"[{k}] {m}", flush=True),
                              exact_blackjack=env_id == "Blackjack-v1", base_seed=base,
                              out=RESULTS / "robustness" / label / env_id / f"seed{base}",
                              checkpoints=store.checkpoint_dir(key, settings))
            store.put(key, settings, record)
            s = summary(record["return_per_seed"], env_id)
            print(f"[{key}] mean {s['mean']:.3f} worst {s['worst']:.3f} p10 {s['p10']:.3f} below {s['below_bound']} "
                  f"in {record['wall_seconds']:.0f} s", flush=True)
    if store.data["cells"]:
        write_text_atomic(RESULTS / "robustness.md", markdown(store))
        write_bytes_atomic(RESULTS / "robustness.png", plot(store))
        print(markdown(store))
    if args.diagnose:
        text = "\n".join(diagnose(store, key) for key in args.diagnose)
        write_text_atomic(RESULTS / "robustness_diagnostics.md", text)
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
