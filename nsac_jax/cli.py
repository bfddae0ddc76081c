"""The ``nsac`` command line: envs, train, eval, rules, explain, export, sinergym setup.

Bad input exits with status 2 and one line on stderr naming the bad value and what is allowed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


class UsageError(Exception):
    """Bad user input: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{self.prog}: {message}")


def _positive(name):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
        return value

    return parse


def _non_negative(name):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
        if value < 0:
            raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    from nsac_jax.algos import ALGOS

    p = _Parser(prog="nsac", description="Neural+Symbolic Actor-Critic: rule-ensemble policies in JAX.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("envs", help="list environment ids with obs size and actions")

    t = sub.add_parser("train", help="train policies (one per seed) and write results to --out",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--env", default="CartPole-v1", help="environment id (see `nsac envs`)")
    t.add_argument("--algo", default="nsac", help=f"learner: {'|'.join(ALGOS)}")
    t.add_argument("--seeds", type=_positive("--seeds"), default=1, help="number of seeds, vmapped in one compiled run")
    t.add_argument("--total-steps", type=_positive("--total-steps"), default=None, help="env steps per seed (default: the env preset's)")
    t.add_argument("--rules", type=_positive("--rules"), default=None, help="rules per action (default 12)")
    t.add_argument("--max-conditions", type=_positive("--max-conditions"), default=None, help="conditions per rule (default 3)")
    t.add_argument("--num-envs", type=_positive("--num-envs"), default=None, help="parallel envs per seed (default 8)")
    t.add_argument("--rollout-steps", type=_positive("--rollout-steps"), default=None, help="steps per env per update (default 64)")
    t.add_argument("--warm-start-steps", type=_non_negative("--warm-start-steps"), default=None, help="env steps of neural A2C warm start (default 0)")
    t.add_argument("--config", default=None, help="TOML file of NSACConfig fields (flags override it)")
    t.add_argument("--eval-episodes", type=_non_negative("--eval-episodes"), default=100, help="greedy evaluation episodes per seed (0 skips)")
    t.add_argument("--checkpoint-every", type=_non_negative("--checkpoint-every"), default=0, help="save a checkpoint every U updates (0: never)")
    t.add_argument("--resume", default=None, help="continue the run saved in this folder")
    t.add_argument("--devices", type=_positive("--devices"), default=None, help="devices to shard seeds over (default: all local)")
    t.add_argument("--seed", type=_non_negative("--seed"), default=0, help="base seed S0; seed i's stream depends on S0 and i only")
    t.add_argument("--out", default="runs/latest", help="output folder")

    e = sub.add_parser("eval", help="evaluate a policy file greedily", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    e.add_argument("--policy", required=True, help="policy file (nsac-policy/1 JSON)")
    e.add_argument("--env", required=True, help="environment id")
    e.add_argument("--episodes", type=_positive("--episodes"), default=100, help="episodes")
    e.add_argument("--seed", type=_non_negative("--seed"), default=0, help="seed")
    e.add_argument("--json", action="store_true", help="print JSON")

    r = sub.add_parser("rules", help="print the rules of a policy file")
    r.add_argument("--policy", required=True, help="policy file")
    r.add_argument("--raw", action="store_true", help="print the exact stored rules instead of the simplified form")

    x = sub.add_parser("explain", help="explain the decision for one state")
    x.add_argument("--policy", required=True, help="policy file")
    x.add_argument("--state", required=True, help='comma-separated feature values, e.g. "0.1,0,-0.02,0.3"')
    x.add_argument("--json", action="store_true", help="print JSON")

    ex = sub.add_parser("export", help="export a policy as a standalone Python module or JSON")
    ex.add_argument("--policy", required=True, help="policy file")
    ex.add_argument("--format", required=True, choices=["python", "json"], help="output format")
    ex.add_argument("--out", required=True, help="output file")

    s = sub.add_parser("sinergym", help="Sinergym/EnergyPlus worker environment")
    ssub = s.add_subparsers(dest="sinergym_command", required=True, parser_class=_Parser)
    setup = ssub.add_parser("setup", help="create the Sinergym/EnergyPlus worker environment")
    setup.add_argument("--python", default=None, help="Python >= 3.12 to build it with (default: found on PATH or pyenv)")
    return p


def _load_policy(path):
    from nsac_jax.policy import PolicyFormatError, RulePolicy

    try:
        return RulePolicy.load(path)
    except PolicyFormatError as e:
        raise UsageError(str(e)) from None


def _parse_state(text: str, policy) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    values = []
    for i, p in enumerate(parts):
        try:
            v = float(p)
        except ValueError:
            raise UsageError(f"--state: value {i} ({p!r}) is not a number") from None
        if v != v or v in (float("inf"), float("-inf")):
            raise UsageError(f"--state: value {i} ({p!r}) is not finite")
        values.append(v)
    if len(values) != len(policy.feature_names):
        raise UsageError(
            f"--state: expected {len(policy.feature_names)} values ({', '.join(policy.feature_names)}), got {len(values)}"
        )
    return values


def cmd_envs(args) -> None:
    import envs

    for env_id in envs.list_envs():
        s = envs.spec(env_id)
        print(f"{env_id:28s} obs {s.obs_dim:4d}  actions {s.num_actions}: {', '.join(s.action_names)}")


def cmd_rules(args) -> None:
    from nsac_jax.rule_text import format_rule, simplify

    policy = _load_policy(args.policy)
    c = policy.complexity()
    print(f"policy for {policy.env}: {c['rules']} rules, {c['conditions']} conditions, {c['parameters']} parameters")
    for name, rules in zip(policy.action_names, policy.actions):
        print(f"\naction {name}:")
        shown = rules if args.raw else sorted((simplify(r) for r in rules), key=lambda r: -abs(r.weight))
        for r in shown:
            print("  " + format_rule(r, policy.feature_names))


def cmd_explain(args) -> None:
    from nsac_jax.rule_text import Condition, Rule, format_conditions, simplify

    policy = _load_policy(args.policy)
    state = _parse_state(args.state, policy)
    info = policy.explain(state)
    if args.json:
        print(json.dumps(info, indent=2))
        return
    print("state: " + ", ".join(f"{n} = {v:g}" for n, v in zip(policy.feature_names, state)))
    for a, name in enumerate(policy.action_names):
        fired = [f for f in info["fired"] if f["action"] == name]
        print(f"\naction {name}: logit {info['logits'][a]:+.4f}, probability {info['probabilities'][a]:.3f}")
        if not fired:
            print("  no rule fires")
        for f in fired:
            rule = simplify(Rule(f["weight"], tuple(Condition(c["index"], c["op"], c["threshold"]) for c in f["rule"])))
            print(f"  {f['weight']:+.4f} because {format_conditions(rule.conditions, policy.feature_names)}")
    print(f"\nchosen action: {info['action_name']} (highest logit)")


def cmd_export(args) -> None:
    from nsac_jax.export import export_python
    from nsac_jax.files import write_text_atomic

    policy = _load_policy(args.policy)
    text = export_python(policy) if args.format == "python" else policy.to_json() + "\n"
    write_text_atomic(args.out, text)
    print(f"wrote {args.out}")


def cmd_eval(args) -> None:
    from nsac_jax.train_cli import evaluate_policy_file

    result = evaluate_policy_file(_load_policy(args.policy), args.env, args.episodes, args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.env}: mean return {result['return_mean']:.3f} +- {result['return_std']:.3f} over {result['episodes']} episodes")


def cmd_sinergym(args) -> None:
    from envs.sinergym_setup import setup_worker_env

    path = setup_worker_env(args.python)
    print(f"Sinergym worker environment ready: {path}")


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command == "train":
            from nsac_jax.train_cli import cmd_train

            cmd_train(args)
        else:
            {"envs": cmd_envs, "rules": cmd_rules, "explain": cmd_explain, "export": cmd_export,
             "eval": cmd_eval, "sinergym": cmd_sinergym}[args.command](args)
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("nsac: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
