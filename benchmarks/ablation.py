"""NSAC ablations on CartPole-v1: rules per action with and without the neural warm start
(the paper's Figure 5), TD(0) vs GAE advantages, greedy vs beam rule search, with and without
rule replacement.

    python benchmarks/ablation.py [--quick] [--seeds 5] [--total-steps 500000] [--warm-steps 50000]

The base run is NSAC's CartPole-v1 preset (12 rules per action, GAE, greedy search,
replacement, no warm start); each variant changes one setting. Every run goes through the same
``run_training`` and greedy evaluation as ``nsac train``, seeds vmapped. Writes
``benchmarks/results/ablation.{json,md,png}`` (``ablation_quick.*`` with ``--quick``); cells
already computed with the same settings are reused (resumable).

``--quick``: rules in {5, 12}, 2 seeds, 16k env steps (warm start 4k), 10 episodes: a smoke test.
"""

from __future__ import annotations

import argparse
import io
import time

from benchmarks.bench_common import RESULTS, Store, add_any_code_flag, fmt, make_config, run_cell
from nsac_jax.util.files import write_bytes_atomic, write_text_atomic

ENV = "CartPole-v1"
RULES = (5, 10, 12, 20, 30, 40, 50)
QUICK_RULES = (5, 12)
SINGLE = {"advantage=td0": {"advantage": "td0"}, "search=beam": {"search": "beam"},
          "replacement=off": {"replacement": False}}


def variants(rules, warm_steps: int) -> dict[str, dict]:
    out = {}
    for k in rules:
        out[f"rules={k}"] = {"num_rules": k}
        out[f"rules={k}, warm start"] = {"num_rules": k, "warm_start_steps": warm_steps}
    out.update(SINGLE)
    return out


def plot(cells: dict, rules) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for suffix, label in (("", "no warm start"), (", warm start", "warm start")):
        recs = [cells.get(f"rules={k}{suffix}") for k in rules]
        ks = [k for k, r in zip(rules, recs) if r]
        if ks:
            ax.errorbar(ks, [r["return_mean"] for r in recs if r], yerr=[r["return_std"] for r in recs if r],
                        marker="o", capsize=3, label=label)
    ax.set_xlabel("rules per action")
    ax.set_ylabel(f"greedy return on {ENV}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small smoke-test version (default: off)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per run (default 5; --quick 2)")
    parser.add_argument("--total-steps", type=int, default=None, help="env steps per seed (default 500000; --quick 16384)")
    parser.add_argument("--warm-steps", type=int, default=None, help="warm-start env steps (default 50000; --quick 4096)")
    parser.add_argument("--episodes", type=int, default=None, help="greedy episodes per seed (default 100; --quick 10)")
    add_any_code_flag(parser)
    args = parser.parse_args(argv)
    q = args.quick
    seeds = args.seeds or (2 if q else 5)
    total = args.total_steps or (16_384 if q else 500_000)
    warm = args.warm_steps or (4_096 if q else 50_000)
    episodes = args.episodes or (10 if q else 100)
    rules = QUICK_RULES if q else RULES
    name = "ablation_quick" if q else "ablation"
    store = Store(RESULTS / f"{name}.json", args.any_code)
    started = time.perf_counter()
    for key, overrides in variants(rules, warm).items():
        settings = {"seeds": seeds, "total_steps": total, "episodes": episodes, **overrides}
        if store.get(key, settings):
            print(f"[{key}] done already, skipped", flush=True)
            continue
        config = make_config("nsac", ENV, total, **overrides)
        record = run_cell("nsac", config, seeds, episodes, lambda m, k=key: print(f"[{k}] {m}", flush=True),
                          checkpoints=store.checkpoint_dir(key, settings))
        store.put(key, settings, record)
        print(f"[{key}] {fmt(record['return_mean'], record['return_std'])} in {record['wall_seconds']:.0f} s", flush=True)
    cells = store.data["cells"]
    base = cells.get("rules=12")
    lines = [f"# NSAC ablations on {ENV}{' (quick smoke-test settings)' if q else ''}", "",
             f"{seeds} seeds, {total:,} env steps per seed, greedy return over {episodes} episodes per seed "
             f"(mean ± std over seeds); warm start = {warm:,} env steps of neural A2C. Written by benchmarks/ablation.py.", "",
             "## Rules per action, with and without warm start (paper Figure 5)", "",
             "| rules per action | no warm start | warm start | parameters (no warm / warm) |", "|---|---|---|---|"]
    for k in rules:
        a, b = cells.get(f"rules={k}"), cells.get(f"rules={k}, warm start")
        cell = lambda r: fmt(r["return_mean"], r["return_std"]) if r else "—"
        par = lambda r: f"{r['parameters_mean']:.1f}" if r else "—"
        lines.append(f"| {k} | {cell(a)} | {cell(b)} | {par(a)} / {par(b)} |")
    lines += ["", "## One change from the base (12 rules, GAE, greedy search, replacement, no warm start)", "",
              "| variant | greedy return | parameters | wall s |", "|---|---|---|---|"]
    for key in ("rules=12", *SINGLE):
        r = cells.get(key)
        label = "base" if key == "rules=12" else key
        lines.append(f"| {label} | {fmt(r['return_mean'], r['return_std']) if r else '—'} | "
                     f"{r['parameters_mean']:.1f} | {r['wall_seconds']:.0f} |" if r else f"| {label} | — | — | — |")
    if base:
        lines += ["", f"Base run: {base['return_mean']:.2f}; total wall time of all cells "
                      f"{sum(r['wall_seconds'] for r in cells.values()) / 60:.1f} min."]
    write_text_atomic(RESULTS / f"{name}.md", "\n".join(lines) + "\n")
    write_bytes_atomic(RESULTS / f"{name}.png", plot(cells, rules))
    print("\n".join(lines))
    print(f"this invocation: {(time.perf_counter() - started) / 60:.1f} min", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
