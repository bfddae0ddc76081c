"""Interpretability benchmark: the size of the NSAC policies the other benchmarks produced.

For each environment of the paper, reads the policy files ``policy_seed*.json`` of its folder and
their per-seed greedy returns, and writes to ``benchmarks/results/rules/``. An env's folder is its
``DEFAULT_EXTRA`` batch (below) where it has one, else ``benchmarks/results/<group>/<env>/`` (groups:
classic_control, tabular, hvac; returns from ``benchmarks/results/<group>.json``'s
``return_per_seed`` or ``<env>/summary.json``'s ``final_return_per_seed``):

* ``complexity.md`` / ``complexity.json``: rules, conditions and parameters (one per weight and
  one per threshold, the paper's count) per env, mean over seeds, of the canonical form that
  ``nsac rules`` prints and of the stored rules, next to the return, and the paper's figures
  (NSAC 61.23 parameters on average over its environments, SYMPOL 95.6);
* ``<env>.txt``: the rules of the best seed's policy as ``nsac rules`` prints them, thresholds
  rounded on states visited by that policy (``--visited``, 0 for full precision).

Environments without policies are listed as missing. ``--extra ENV=DIR`` adds (or replaces) an
env with the policies of another run folder, e.g. one written by ``nsac train --out DIR`` or a
batch of ``benchmarks/robustness.py`` (``results/robustness/<variant>/<env>/seed<B>``, whose
returns come from ``robustness.json``). Without a folder of their own (``--no-default-extra``), the
HVAC surrogates' policies are read from ``benchmarks/results/hvac_policies/<env>_seed*.json``
with their returns from ``hvac.json``.

**Pareto picture** (compact-policy issue): per env, ``pareto_<env>.png`` plots greedy return
against parameters (mean over seeds) of every policy family measured: the saved per-action
policies (K = 12, C = 3, full budget), the cells of ``benchmarks/rule_count.py`` (per-action and
shared K, ``rule_count.json``), the pruned policies of ``benchmarks/prune.py`` (held-out
returns), the 10-seed batches of ``benchmarks/robustness.py`` (every variant; ``pareto.md`` also
gives the mean without the batches whose actor started from a policy file, such as the imitated
RBC, since their rules are the controller's more than learned), and as reference points SYMPOL's published sizes (CartPole 500 with 39.4 nodes, Acrobot
-80 with 78.6) and the SYMPOL and D-SDT cells of ``table1.json`` and ``trees.json`` (trained
here; their node count is also their parameter count, one per threshold plus one per leaf). ``pareto.md`` /
``pareto.json`` list the points and per env the smallest NSAC policy meeting the return target,
else the smallest size at the best return and the best return within the parameter target.
Targets: return CartPole >= 495, Acrobot >= -85, MountainCar >= -115, Blackjack within 0.01 of
the optimum, HVAC no worse than the current NSAC cell; parameters CartPole <= 25 (moonshot <=
12), Acrobot <= 50, MountainCar <= 40, Blackjack <= 30, mean over the Table 1 envs < 40. Missing families are listed, not invented.

    .venv/bin/python benchmarks/interpretability.py [--visited 2000] [--extra MountainCar-v0=/tmp/mc]
        [--no-default-extra]

By default (``DEFAULT_EXTRA``) the envs whose current preset was trained as a 10-seed batch of its
own are read from that batch: ``MountainCar-v0`` and ``Blackjack-v1`` from
``benchmarks/results/policies/<env>``, the HVAC surrogates from
``benchmarks/results/robustness/baseline/<env>/seed0``; ``--extra`` replaces them per env, and
``--no-default-extra`` reads every env from its group folder. The committed ``rules/`` files are
this default's output.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

import envs
from benchmarks.bench_common import REPOSITORY, OneLineParser, Store
from benchmarks.prune import batch_stores
from benchmarks.rule_count import HVAC_ENVS, PARAMETER_TARGETS, RETURN_TARGETS
from benchmarks.rule_count import return_target as rule_count_target
from nsac_jax.policies.policy import RulePolicy
from nsac_jax.util.files import write_json_atomic, write_text_atomic

RESULTS = Path(__file__).parent / "results"
TARGET_SEEDS = 10  # seeds a family needs before its mean counts as meeting a return target
PAPER_ENVS = {
    "classic_control": ("CartPole-v1", "MountainCar-v0", "Acrobot-v1"),
    "tabular": ("Blackjack-v1", "Postman-v0"),
    "hvac": ("HVAC-1Zone-v0", "HVAC-5Zone-v0"),
}
# Envs whose current preset's policies are a 10-seed batch of their own, repository-relative.
DEFAULT_EXTRA = {
    "MountainCar-v0": "benchmarks/results/policies/MountainCar-v0",
    "Blackjack-v1": "benchmarks/results/policies/Blackjack-v1",
    "HVAC-1Zone-v0": "benchmarks/results/robustness/baseline/HVAC-1Zone-v0/seed0",
    "HVAC-5Zone-v0": "benchmarks/results/robustness/baseline/HVAC-5Zone-v0/seed0",
}
PAPER_NSAC_PARAMETERS = 61.23  # mean over the paper's environments
PAPER_SYMPOL_PARAMETERS = 95.6
SYMPOL_PUBLISHED = {"CartPole-v1": (39.4, 500.0), "Acrobot-v1": (78.6, -80.0)}  # (tree nodes, return), REFERENCE.md
HVAC_POLICIES = RESULTS / "hvac_policies"
TREE_LEARNERS = {"sympol": "SYMPOL", "dsdt": "D-SDT"}  # table1.py's tree cells, by algo


def _seed_of(path: Path) -> int:
    return int(re.search(r"_?seed(\d+)\.json$", path.name).group(1))


def _policy_paths(env: str, folder: Path) -> list[Path]:
    """The saved policies of ``env``: ``folder/policy_seed*.json``, or the HVAC surrogates'
    ``hvac_policies/<env>_seed*.json``."""
    paths = list(folder.glob("policy_seed*.json")) or list(HVAC_POLICIES.glob(f"{env}_seed*.json"))
    return sorted(paths, key=_seed_of)


def _returns(folder: Path, group_file: Path, env: str) -> list[float] | None:
    summary = folder / "summary.json"
    if summary.exists():
        values = json.loads(summary.read_text()).get("final_return_per_seed")
        if values:
            return values
    robustness = RESULTS / "robustness"
    if folder.resolve().is_relative_to(robustness.resolve()):  # <variant>/<env>/seed<B>: a robustness.json cell
        variant, env_id, base = folder.resolve().relative_to(robustness.resolve()).parts
        cell = json.loads((RESULTS / "robustness.json").read_text())["cells"].get(f"{variant}|{env_id}|{base[4:]}")
        return cell["return_per_seed"] if cell else None
    if group_file.exists():
        entry = json.loads(group_file.read_text()).get(env, {})
        return entry.get("return_per_seed") or entry.get("nsac", {}).get("return_per_seed")
    return None


def env_report(env: str, folder: Path, group_file: Path, visited: int) -> dict:
    """Complexity per seed and its mean, returns, and the best seed's rule text."""
    paths = _policy_paths(env, folder)
    policies = [RulePolicy.load(p) for p in paths]
    seeds = [_seed_of(p) for p in paths]
    returns = _returns(folder, group_file, env)
    canonical = [p.complexity() for p in policies]
    stored = [p.complexity(raw=True) for p in policies]
    best = int(np.argmax(returns)) if returns and len(returns) == len(policies) else 0
    policy = policies[best]
    states, sample = None, ""
    if visited:
        from nsac_jax.running.visited import visited_states

        states = visited_states(policy, num_states=visited, seed=0)
        sample = f" visited by the stochastic policy in {env} (seed 0)"
    header = f"# {env}, seed {seeds[best]} of {folder}" + (f" (greedy return {returns[best]:.2f})" if returns else "")
    text = header + "\n" + policy.rules_text(states=states, sample=sample) + "\n"
    return {
        "env": env, "folder": str(paths[0].parent.relative_to(RESULTS.parent.parent)), "seeds": seeds, "return_per_seed": returns,
        "return_mean": float(np.mean(returns)) if returns else None,
        "complexity_per_seed": canonical, "stored_complexity_per_seed": stored,
        "rules": float(np.mean([c["rules"] for c in canonical])),
        "conditions": float(np.mean([c["conditions"] for c in canonical])),
        "parameters": float(np.mean([c["parameters"] for c in canonical])),
        "stored_parameters": float(np.mean([c["parameters"] for c in stored])),
        "rules_file": f"{env}.txt", "rules_seed": seeds[best], "text": text,
    }


def _table(reports: list[dict], missing: list[str]) -> str:
    lines = ["| env | seeds | greedy return (mean) | rules | conditions | parameters | stored parameters | rules of |",
             "|---|---|---|---|---|---|---|---|"]
    for r in reports:
        ret = "n/a" if r["return_mean"] is None else f"{r['return_mean']:.2f}"
        lines.append(f"| {r['env']} | {len(r['seeds'])} | {ret} | {r['rules']:.1f} | {r['conditions']:.1f} | "
                     f"{r['parameters']:.2f} | {r['stored_parameters']:.2f} | [seed {r['rules_seed']}]({r['rules_file']}) |")
    if reports:
        mean = np.mean([r["parameters"] for r in reports])
        lines.append(f"| **mean over {len(reports)} env(s)** | | | | | **{mean:.2f}** | | |")
    lines += ["", f"Paper: NSAC {PAPER_NSAC_PARAMETERS} parameters on average over its environments, "
              f"SYMPOL {PAPER_SYMPOL_PARAMETERS}. Parameters = one per weight + one per threshold, counted on "
              "the canonical form `nsac rules` prints (the same function as the stored rules; 'stored' counts "
              "the rules as trained)."]
    if missing:
        lines += ["", "Missing (no policy files found): " + ", ".join(missing) + "."]
    return "\n".join(lines) + "\n"


def return_target(env: str) -> float | None:
    """The env's return target (``rule_count.return_target``: HVAC, Table 1's NSAC cell), None
    for an env without one (Postman)."""
    return rule_count_target(env) if env in RETURN_TARGETS or env in HVAC_ENVS else None


def pareto_points(env: str, report: dict | None) -> list[dict]:
    """Every measured (parameters, greedy return) point of ``env``: means over seeds."""
    points = []
    if report and report["return_mean"] is not None:
        points.append({"family": "saved (per-action K=12, C=3)", "parameters": report["parameters"],
                       "return": report["return_mean"], "seeds": len(report["seeds"]), "source": report["folder"]})
    store = RESULTS / "rule_count.json"
    cells = json.loads(store.read_text())["cells"] if store.exists() else {}
    for key, c in sorted(cells.items()):
        if c["env"] == env:
            cfg = c["config"]
            points.append({"family": f"{cfg['rule_basis']} K={cfg['num_rules']} C={cfg['max_conditions']} "
                                     f"{c['env_steps_per_seed'] // 1000}k steps",
                           "parameters": c["parameters_mean"], "return": c["return_mean"], "seeds": c["seeds"],
                           "source": f"rule_count.json {key}"})
    for tag, pruned in batch_stores(RESULTS / "prune", env):
        rows = json.loads(pruned.read_text()).values()
        points.append({"family": f"pruned ({tag or 'from saved'})",
                       "parameters": float(np.mean([r["parameters_after"] for r in rows])),
                       "return": float(np.mean([r["holdout_after"] for r in rows])), "seeds": len(rows),
                       "source": f"prune/{pruned.name} (held-out episodes)"})
    if env in SYMPOL_PUBLISHED:
        nodes, ret = SYMPOL_PUBLISHED[env]
        points.append({"family": "SYMPOL (published, nodes)", "parameters": nodes, "return": ret, "seeds": None,
                       "source": "REFERENCE.md", "reference": True})
    return points + batch_points(env) + tree_points(env)


def batch_points(env: str) -> list[dict]:
    """The 10-seed batches of ``benchmarks/robustness.py`` on ``env`` (every variant; its
    controllers' cells are not policies), mean parameters and greedy return over the batch's seeds.
    A batch whose config starts the actor from a policy file (``init_policy``, e.g. the imitated RBC)
    is marked ``started_from`` that file."""
    cells = Store(RESULTS / "robustness.json").data["cells"]
    points = []
    for key, c in sorted(cells.items()):
        variant, cell_env, base = key.split("|")
        if cell_env != env or variant == "controllers":
            continue
        start = c["settings"]["config"].get("init_policy") or None
        points.append({"family": f"batch {variant} (seeds {base}-{int(base) + c['seeds'] - 1})",
                       "parameters": c["parameters_mean"], "return": c["return_mean"], "seeds": c["seeds"],
                       "source": f"robustness.json {key}", **({"started_from": start} if start else {})})
    return points


def tree_points(env: str) -> list[dict]:
    """The tree learners' cells of ``env`` in ``table1.json`` and ``trees.json`` (the published 1M
    budget; a cell it took from Table 1 is listed once), mean nodes and greedy return over seeds,
    as reference points: trained in this harness, but not rule policies."""
    points = []
    for name in ("table1.json", "trees.json"):
        cells = Store(RESULTS / name).data["cells"]
        points += [{"family": f"{TREE_LEARNERS[c['algo']]} (measured, {c['env_steps_per_seed'] // 1000}k steps, nodes)",
                    "parameters": c["nodes_mean"], "return": c["return_mean"], "seeds": c["seeds"],
                    "source": f"{name} {key}", "reference": True}
                   for key, c in sorted(cells.items())
                   if c["env"] == env and c["algo"] in TREE_LEARNERS and "reused_from" not in c]
    return points


def pareto_summary(env: str, points: list[dict], target: float | None, learned_only: bool = False) -> dict:
    """The smallest measured policy meeting the return target on at least :data:`TARGET_SEEDS`
    seeds (the issue's "10 seeds each"; a 4-seed screen is a point, not a claim), else the smallest
    size at the best return and the best return within the parameter target (references excluded;
    with ``learned_only`` also the batches started from a policy file, such as the imitated RBC)."""
    ours = [p for p in points if not p.get("reference") and not (learned_only and "started_from" in p)]
    size = PARAMETER_TARGETS.get(env)
    met = [p for p in ours if target is not None and p["return"] >= target and (p["seeds"] or 0) >= TARGET_SEEDS]
    within = [p for p in ours if size is not None and p["parameters"] <= size]
    return {"env": env, "return_target": target, "parameter_target": size,
            "smallest_meeting_return": min(met, key=lambda p: p["parameters"]) if met else None,
            "best_return_within_size": max(within, key=lambda p: p["return"]) if within else None,
            "best_return": max(ours, key=lambda p: p["return"]) if ours else None}


def plot_pareto(env: str, points: list[dict], target: float | None, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot()
    families = {"saved": "o", "per_action": "s", "shared": "^", "pruned": "D", "batch": "v", "SYMPOL": "*", "D-SDT": "P"}
    for p in points:
        marker = next(m for name, m in families.items() if p["family"].startswith(name))
        ax.scatter(p["parameters"], p["return"], marker=marker, s=80 if marker in "*P" else 40,
                   color="grey" if p.get("reference") else None)
        ax.annotate(p["family"], (p["parameters"], p["return"]), fontsize=6, xytext=(3, 3), textcoords="offset points")
    if target is not None:
        ax.axhline(target, linestyle="--", color="green", linewidth=0.8, label=f"return target {target:.4g}")
    if env in PARAMETER_TARGETS:
        ax.axvline(PARAMETER_TARGETS[env], linestyle=":", color="red", linewidth=0.8,
                   label=f"parameter target {PARAMETER_TARGETS[env]}")
    ax.set_xlabel("parameters (canonical form; SYMPOL, D-SDT: tree nodes)")
    ax.set_ylabel("greedy return (mean over seeds)")
    ax.set_title(env)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def _mean_smallest(summaries: list[dict]) -> tuple[float | None, int]:
    """The mean of the smallest sizes meeting the return, and over how many envs (those with one)."""
    sizes = [s["smallest_meeting_return"]["parameters"] for s in summaries if s["smallest_meeting_return"]]
    return (float(np.mean(sizes)) if sizes else None), len(sizes)


def _pareto_table(summaries: list[dict], learned: list[dict], points: dict[str, list[dict]]) -> str:
    def cell(p):
        return "—" if p is None else f"{p['family']}: {p['parameters']:.1f} parameters, return {p['return']:.4g} ({p['seeds']} seeds)"

    lines = ["# Return against parameters (benchmarks/interpretability.py)", "",
             "| env | return target | parameter target | smallest meeting the return | best return within the size | best return |",
             "|---|---|---|---|---|---|"]
    for s in summaries:
        target = "—" if s["return_target"] is None else f"{s['return_target']:.4g}"
        size = "—" if s["parameter_target"] is None else f"<= {s['parameter_target']}"
        lines.append(f"| {s['env']} | {target} | {size} | {cell(s['smallest_meeting_return'])} | "
                     f"{cell(s['best_return_within_size'])} | {cell(s['best_return'])} |")
    (mean, count), (mean_learned, count_learned) = _mean_smallest(summaries), _mean_smallest(learned)
    started = {p["started_from"] for pts in points.values() for p in pts if "started_from" in p}
    lines += ["", f"Mean of the smallest sizes meeting the return, over the {count} env(s) that have one: "
              f"{mean:.1f} (target < 40 over every Table 1 env)." if count else ""]
    if started and count_learned:
        lines += ["", f"Without the batches whose actor started from a policy file ({', '.join(sorted(started))}: "
                  f"the imitated controller, not learned): {mean_learned:.1f} over {count_learned} env(s)."]
    lines += ["", "## Points", "",
              "| env | family | parameters | greedy return | seeds | source |", "|---|---|---|---|---|---|"]
    for env, pts in points.items():
        for p in pts:
            lines.append(f"| {env} | {p['family']} | {p['parameters']:.1f} | {p['return']:.4g} | {p['seeds'] or '—'} | {p['source']} |")
    return "\n".join(lines) + "\n"


def pareto(reports: list[dict], envs_: list[str], out: Path) -> None:
    """``pareto_<env>.png`` per env and ``pareto.md`` / ``pareto.json``."""
    by_env = {r["env"]: r for r in reports}
    points, summaries, learned = {}, [], []
    for env in envs_:
        report = by_env.get(env)
        pts = pareto_points(env, report)
        if not pts:
            continue
        target = return_target(env)
        points[env] = pts
        summaries.append(pareto_summary(env, pts, target))
        learned.append(pareto_summary(env, pts, target, learned_only=True))
        plot_pareto(env, pts, target, out / f"pareto_{env}.png")
    text = _pareto_table(summaries, learned, points)
    write_text_atomic(out / "pareto.md", text)
    write_json_atomic(out / "pareto.json", {"points": points, "summaries": summaries,
                                             "summaries_learned_only": learned})
    print(text)


def _parse_extra(parser: argparse.ArgumentParser, items: list[str]) -> dict[str, Path]:
    """``ENV=DIR`` items -> {env: resolved folder}; a malformed item or a missing folder is a parser error."""
    extra = {}
    for item in items:
        env, sep, folder = item.partition("=")
        if not sep or not env or not folder:
            parser.error(f"--extra: expected ENV=DIR, got {item!r}")
        try:
            envs.spec(env)
        except ValueError:
            parser.error(f"--extra: unknown environment {env!r}")
        if not Path(folder).is_dir():
            parser.error(f"--extra: {env}'s folder {folder!r} is not a directory")
        extra[env] = Path(folder).resolve()
    return extra


def run_folders(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, Path]:
    """The envs read from a run folder of their own: ``DEFAULT_EXTRA`` (unless ``--no-default-extra``;
    a default folder without policy files is a parser error), then ``--extra``, which wins."""
    folders = {}
    for env, folder in ({} if args.no_default_extra else DEFAULT_EXTRA).items():
        folders[env] = REPOSITORY / folder
        if not list(folders[env].glob("policy_seed*.json")):
            parser.error(f"DEFAULT_EXTRA: {env}'s folder {folder} has no policy_seed*.json; pass --extra or "
                         "--no-default-extra")
    return {**folders, **_parse_extra(parser, args.extra)}


def build_parser() -> OneLineParser:
    """The command line of :func:`main`."""
    parser = OneLineParser(description=__doc__.split("\n\n")[0],
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--visited", type=int, default=2000, help="visited states for threshold rounding (0: none)")
    parser.add_argument("--extra", action="append", default=[],
                        help="ENV=DIR: read ENV's policies from another run folder (replaces its default)")
    parser.add_argument("--no-default-extra", action="store_true",
                        help="read every env from its group folder (HVAC: hvac_policies/), not from DEFAULT_EXTRA's batches")
    parser.add_argument("--out", default=str(RESULTS / "rules"), help="output folder")
    return parser


def main(argv=None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.visited < 0:
        parser.error(f"--visited: must be >= 0, got {args.visited}")
    folders = {env: (RESULTS / group / env, RESULTS / f"{group}.json") for group, envs_ in PAPER_ENVS.items() for env in envs_}
    for env, folder in run_folders(parser, args).items():
        folders[env] = (folder, folder / "missing-group.json")
    out = Path(args.out)
    reports, missing = [], []
    for env, (folder, group_file) in folders.items():
        if not _policy_paths(env, folder):
            missing.append(env)
            continue
        print(f"[{env}] reading {folder}", flush=True)
        report = env_report(env, folder, group_file, args.visited)
        write_text_atomic(out / report["rules_file"], report.pop("text"))
        reports.append(report)
    table = _table(reports, missing)
    write_text_atomic(out / "complexity.md", table)
    write_json_atomic(out / "complexity.json", {
        "envs": reports, "missing": missing, "mean_parameters": float(np.mean([r["parameters"] for r in reports])) if reports else None,
        "paper_nsac_parameters": PAPER_NSAC_PARAMETERS, "paper_sympol_parameters": PAPER_SYMPOL_PARAMETERS})
    print(table)
    pareto(reports, list(folders), out)


if __name__ == "__main__":
    main()
