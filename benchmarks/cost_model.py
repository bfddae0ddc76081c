"""How the time of one NSAC update grows with each of its sizes (speed issue, part 2).

Two measurements, each varying one factor at a time around a base point, then fitting the
exponent ``b`` of ``time ~ factor^b`` by least squares on the log-log points:

- **boost step** (synthetic data, every factor free): one ``boosting.boost_step`` of a full
  ensemble (so it takes the replace path, as in most of a run) on random states x [n, d], random
  actions, advantages and behaviour policies over A actions, vmapped over the seeds. Factors:
  n (samples per update), d (features), A (actions), K (rules per action), C (conditions per
  rule), T (thresholds per feature), seeds. Base: n = 1024, d = 4, A = 2, K = 12, C = 3, T = 8,
  8 seeds (CartPole's shapes).
- **update** (``Trainer.update`` as training runs it, after ``--warm-updates`` updates, timed as
  ``update_profile.py`` does): CartPole-v1's preset at 8 seeds, varying n (envs x 128 steps),
  K, C, T and seeds; plus one wide-observation env through the generic gymnax path,
  Breakout-MinAtar (d = 400 binary features, A = 3), at the base shapes.

Writes ``results/cost_model.json``, ``results/cost_model.md`` (table, exponents, what dominates)
and ``results/cost_model.png`` (log-log, one panel per factor). Wall times: run it alone on a
quiet machine. Each point is the best of ``--repeats`` calls in each of ``--rounds`` rounds that
interleave all points (on this 2-core machine one point timed twice in a row differed by up to
1.7x; a slow spell hits one round of every point, not one point).

    python benchmarks/cost_model.py [--repeats 15] [--warm-updates 30] [--report-only]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.update_profile import PreparedCell, best_time, prepare_cell, time_stages
from nsac_jax.core import boosting, ogb, propositions
from nsac_jax.core.rules import empty_ensemble
from nsac_jax.learning.nsac import policy_gradient_loss
from nsac_jax.util.files import write_json_atomic, write_text_atomic

RESULTS = Path(__file__).parent / "results"
BASE = {"n": 1024, "d": 4, "A": 2, "K": 12, "C": 3, "T": 8, "seeds": 8}
BOOST_SWEEP = {"n": [256, 512, 1024, 2048, 4096], "d": [2, 4, 16, 64, 256], "A": [2, 3, 5, 8],
               "K": [4, 8, 12, 24], "C": [1, 2, 3, 5], "T": [4, 8, 16, 32], "seeds": [1, 4, 8, 16, 32]}
UPDATE_SWEEP = {"n": [256, 512, 1024, 2048, 4096], "K": [4, 8, 12, 24], "C": [1, 2, 3, 5], "T": [4, 8, 16, 32],
                "seeds": [1, 4, 8, 16, 32]}
UPDATE_ENV, WIDE_ENV, ROLLOUT_STEPS = "CartPole-v1", "Breakout-MinAtar", 128
LOSS = policy_gradient_loss(kl_coef=0.5, entropy_coef=0.01)


def synthetic_batch(key: jax.Array, n: int, d: int, num_actions: int, num_thresholds: int) -> boosting.Batch:
    """Random states x [n, d], actions, advantages and behaviour log-probs [n, A], every action
    legal, quantile thresholds; the candidates' extents built once, as the actor's batch has them."""
    kx, ka, kadv, kp = jax.random.split(key, 4)
    x = jax.random.normal(kx, (n, d))
    old = jax.nn.log_softmax(jax.random.normal(kp, (n, num_actions)))
    targets = (jax.random.randint(ka, (n,), 0, num_actions), jax.random.normal(kadv, (n,)), old,
               jnp.ones((n, num_actions), bool))
    props = propositions.quantile_thresholds(x, num_thresholds)
    return boosting.Batch(x, targets, jnp.full(n, 1.0 / n), props, ogb.candidate_extents(x, props))


def prepare_boost_step(point: dict):
    """(jitted replace-path boost step vmapped over the seeds, its inputs (full ensembles, batches))
    at ``point``."""
    cfg = boosting.SearchConfig()

    def fill_then_batch(key):
        batch = synthetic_batch(key, point["n"], point["d"], point["A"], point["T"])
        ensemble = empty_ensemble(point["A"], point["K"], point["C"])
        ensemble = jax.lax.scan(lambda e, _: (boosting.boost_step(e, batch, LOSS, cfg)[0], None),
                                ensemble, None, length=point["K"])[0]
        return ensemble, batch

    keys = jax.random.split(jax.random.key(0), point["seeds"])
    inputs = jax.jit(jax.vmap(fill_then_batch))(keys)
    return jax.jit(jax.vmap(lambda e, b: boosting.boost_step(e, b, LOSS, cfg))), inputs


def prepare_update(factor: str, value: int, warm_updates: int, env_id: str = UPDATE_ENV) -> PreparedCell:
    """``env_id``'s update (rollout, critic, boost step, update) with ``factor`` = ``value``."""
    point = {**BASE, factor: value}
    overrides = {"num_envs": point["n"] // ROLLOUT_STEPS, "rollout_steps": ROLLOUT_STEPS,
                 "num_rules": point["K"], "max_conditions": point["C"], "num_thresholds": point["T"]}
    return prepare_cell(env_id, point["seeds"], warm_updates, ("rollout", "critic", "boost step", "update"),
                        **overrides)


def timed_rounds(prepared: list, time_one, rounds: int) -> list:
    """Time every prepared point once per round, the rounds interleaved (a slow spell of the
    machine then hits one round of every point, not every repeat of one point); -> per point
    the best over the rounds (``time_one`` returns ms, or a dict of ms: best per key)."""
    best = [None] * len(prepared)
    for r in range(rounds):
        for i, p in enumerate(prepared):
            ms = time_one(p)
            if best[i] is None:
                best[i] = ms
            elif isinstance(ms, dict):
                best[i] = {k: min(v, ms[k]) for k, v in best[i].items()}
            else:
                best[i] = min(best[i], ms)
        print(f"round {r + 1} of {rounds} timed (load {os.getloadavg()[0]:.1f})", flush=True)
    return best


def exponent(values, times) -> float:
    """Least-squares slope of log(time) on log(value)."""
    return float(np.polyfit(np.log(values), np.log(times), 1)[0])


def fit(points: list[dict], get) -> dict:
    """Each varied factor's exponent, from ``get(point)`` (ms) over its points."""
    by_factor = {}
    for p in points:
        by_factor.setdefault(p["factor"], []).append(p)
    return {f: exponent([p["value"] for p in ps], [get(p) for p in ps]) for f, ps in by_factor.items() if len(ps) > 1}


def report(result: dict) -> str:
    boost, update = result["boost_step"], result["update"]
    b_exp = fit(boost, lambda p: p["ms"])
    u_exp, s_exp = fit(update, lambda p: p["ms"]["update"]), fit(update, lambda p: p["ms"]["boost step"])
    lines = ["# Cost model of one NSAC update", "",
             "Milliseconds, all seeds together (vmapped), best of the repeats; one factor varied at a time around "
             f"the base {', '.join(f'{k} = {v}' for k, v in BASE.items())}; each point the best of "
             f"{result['rounds']} interleaved rounds of {result['repeats']} calls. Generated by "
             f"`benchmarks/cost_model.py` (load average at the end: {result['load_average_at_end'][0]:.1f}).",
             "", "## Exponents (time ~ factor^b)", "",
             "| factor | boost step, synthetic | boost step inside the update | whole update |", "|---|---|---|---|"]
    for f in BOOST_SWEEP:
        cells = [f"{b_exp[f]:.2f}" if f in b_exp else "",
                 f"{s_exp[f]:.2f}" if f in s_exp else "", f"{u_exp[f]:.2f}" if f in u_exp else "(not varied)"]
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    lines += ["", "## Boost step on synthetic data", "", "| factor | value | ms |", "|---|---|---|"]
    lines += [f"| {p['factor']} | {p['value']} | {p['ms']:.1f} |" for p in boost]
    lines += ["", f"## Update on {UPDATE_ENV} (and {WIDE_ENV} at the base)", "",
              "| env | factor | value | rollout | critic | boost step | update | largest stage |",
              "|---|---|---|---|---|---|---|---|"]
    for p in update + [result["wide"]]:
        ms = p["ms"]
        top = max(("rollout", "critic", "boost step"), key=lambda s: ms[s])
        lines.append(f"| {p['env']} (d = {p['obs_dim']}, A = {p['num_actions']}) | {p['factor']} | {p['value']} | "
                     f"{ms['rollout']:.1f} | {ms['critic']:.1f} | {ms['boost step']:.1f} | {ms['update']:.1f} | "
                     f"{top} ({100 * ms[top] / ms['update']:.0f}%) |")
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    factors = list(BOOST_SWEEP)
    fig, axes = plt.subplots(1, len(factors), figsize=(3 * len(factors), 3), sharey=True)
    for ax, f in zip(axes, factors):
        for label, points, key in (("boost step (synthetic)", result["boost_step"], None),
                                   ("update", result["update"], "update"),
                                   ("boost step in update", result["update"], "boost step")):
            ps = [p for p in points if p["factor"] == f]
            if len(ps) > 1:
                ax.loglog([p["value"] for p in ps], [p["ms"] if key is None else p["ms"][key] for p in ps],
                          "o-", label=label)
        ax.set_xlabel(f)
    axes[0].set_ylabel("ms per update (all seeds)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="timed calls per point and round, best kept")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds over all points, best kept")
    ap.add_argument("--warm-updates", type=int, default=30, help="updates trained before timing an update point")
    ap.add_argument("--report-only", action="store_true", help="rewrite cost_model.md/.png from cost_model.json")
    args = ap.parse_args()
    if min(args.repeats, args.rounds, args.warm_updates) < 1:
        ap.error("--repeats, --rounds and --warm-updates must be >= 1")
    path = RESULTS / "cost_model.json"
    if args.report_only:
        result = json.loads(path.read_text())
    else:
        boost_points = [(f, v) for f, values in BOOST_SWEEP.items() for v in values]
        boost_prepared = [prepare_boost_step({**BASE, f: v}) for f, v in boost_points]
        print(f"{len(boost_prepared)} boost-step points compiled", flush=True)
        boost_ms = timed_rounds(boost_prepared, lambda p: 1e3 * best_time(p[0], p[1], args.repeats), args.rounds)
        boost = [{"factor": f, "value": v, "ms": ms} for (f, v), ms in zip(boost_points, boost_ms)]
        del boost_prepared
        update_points = [(f, v, UPDATE_ENV) for f, values in UPDATE_SWEEP.items() for v in values]
        update_points.append(("d", 400, WIDE_ENV))
        cells = [prepare_update(f, v, args.warm_updates, env_id) for f, v, env_id in update_points]
        print(f"{len(cells)} update points trained and compiled", flush=True)
        update_ms = timed_rounds(cells, lambda c: time_stages(c, args.repeats), args.rounds)
        update = [{"factor": f, "value": v, "env": c.record["env"], "obs_dim": c.record["obs_dim"],
                   "num_actions": c.record["num_actions"], "ms": ms}
                  for (f, v, _), c, ms in zip(update_points, cells, update_ms)]
        wide = update.pop()
        result = {"base": BASE, "boost_step": boost, "update": update, "wide": wide, "rounds": args.rounds,
                  "repeats": args.repeats, "load_average_at_end": os.getloadavg(),
                  "jax_version": jax.__version__, "cpu_count": os.cpu_count()}
        write_json_atomic(path, result)
    write_text_atomic(RESULTS / "cost_model.md", report(result))
    plot(result, RESULTS / "cost_model.png")
    print(report(result))


if __name__ == "__main__":
    main()
