"""The ``nsac`` command line: envs, train, eval, rules, explain, export, prune, sinergym setup.

Bad input exits with status 2 and one line on stderr naming the bad value and what is allowed;
a host-callback env (``sinergym:``) whose workers fail past the restart limit exits with status
75 (``envs.host_env.EXIT_STATUS``) and one line; SIGINT/SIGTERM exit with 130/143.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from nsac_jax.util.errors import UsageError
from nsac_jax.util.seeds import MAX_SEED, check_seed


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{self.prog}: {message}")


def _at_least(low, kind=int):
    """argparse type: an integer (``kind=float``: a finite number) >= ``low``."""
    what = "an integer" if kind is int else "a finite number"

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what} >= {low:g}, got {text!r}") from None
        if not (value >= low and math.isfinite(value)):
            raise argparse.ArgumentTypeError(f"expected {what} >= {low:g}, got {text}")
        return value

    return parse


def _int_at_least(low: int):
    return _at_least(low, int)


def _seed(text):
    """argparse type: a seed, an integer in [0, MAX_SEED] (``nsac_jax.util.seeds``)."""
    try:
        return check_seed(int(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, {MAX_SEED}] (a 32-bit seed), got {text!r}") from None


def _number_at_least(low: float):
    return _at_least(low, float)


VALUE_FLAGS_TAKING_NEGATIVES = ("--state", "--fixed", "--max-drop")


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--state -0.5,0.1`` -> ``--state=-0.5,0.1`` (argparse would read the value as a flag)."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in VALUE_FLAGS_TAKING_NEGATIVES and i + 1 < len(argv) and argv[i + 1].startswith("-") and not argv[i + 1].startswith("--"):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def _add_host_env_flags(parser) -> None:
    """Worker-fault flags of host-callback envs (``sinergym:``), see ``envs.host_env``."""
    from envs.host_env import EXIT_STATUS, RestartPolicy

    parser.add_argument("--max-restarts", type=_int_at_least(0), default=RestartPolicy().max_restarts,
                        help="worker restarts allowed per sinergym: env in any hour before the run stops "
                        f"(exit status {EXIT_STATUS})")
    parser.add_argument("--keep-workspaces", action="store_true", help="keep every sinergym: worker's "
                        "workspace and log (default: removed after a normal end, kept for a failed worker)")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each default once: appended as ``(default: X)`` unless the help already says it, or
    there is none worth saying (None, False)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is None or action.default is False or "default" in text:
            return text
        return super()._get_help_string(action)


def _target(argv) -> tuple[str, str]:
    """The ``--algo`` and ``--env`` of an ``nsac train`` command line (defaults where absent or
    unknown), so that ``--help`` can show the defaults that run would use."""
    import envs
    from nsac_jax.running.learners import ALGOS

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--algo", default="nsac")
    pre.add_argument("--env", default="CartPole-v1")
    known, _ = pre.parse_known_args(list(argv or []))
    algo = known.algo if known.algo in ALGOS else "nsac"
    env = known.env if known.env in envs.list_envs() else "CartPole-v1"
    return algo, env


def _config_flag_help(what: str, field: str, algo: str, env: str) -> str:
    """``what`` plus the value ``--algo algo --env env`` uses when the flag is absent, and why."""
    from nsac_jax.running.learners import ALGOS

    sources = ALGOS[algo].config_cls.default_sources(env)
    if field not in sources:
        return f"{what} (not a setting of --algo {algo})"
    value, source = sources[field]
    return f"{what} (default for --algo {algo} --env {env}: {value}, {source})"


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The ``nsac`` parser; ``argv`` (the command line) picks the learner and env whose
    defaults ``nsac train --help`` shows."""
    from nsac_jax.running.learners import ALGOS

    p = _Parser(prog="nsac", description="Neural+Symbolic Actor-Critic: rule-ensemble policies in JAX.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("envs", help="list environment ids with obs size and actions")

    algo, env = _target(argv)
    t = sub.add_parser("train", help="train policies (one per seed) and write results to --out",
                       formatter_class=_HelpFormatter,
                       description="Settings a flag leaves out come from the learner's config for the env: "
                       "the env's preset where it has one, else the learner's default (see README, 'Code map').")
    t.add_argument("--env", default="CartPole-v1", help="environment id (see `nsac envs`)")
    t.add_argument("--algo", default="nsac", help=f"learner: {'|'.join(ALGOS)}")
    t.add_argument("--seeds", type=_int_at_least(1), default=1, help="number of seeds, vmapped in one compiled run")
    from nsac_jax.cli.train import CONFIG_FLAGS

    for flag, (field, what) in CONFIG_FLAGS.items():
        low = 0 if field in ("warm_start_steps", "critic_warmup_steps") else 1
        t.add_argument(flag, type=_int_at_least(low), default=None, help=_config_flag_help(what, field, algo, env))
    t.add_argument("--rule-basis", choices=("per_action", "shared"), default=None,
                   help=_config_flag_help("one rule set per action, or one shared by all actions (README, 'Shared rule basis')",
                                          "rule_basis", algo, env))
    t.add_argument("--action-mask", action="store_const", const=True, default=None,
                   help="honour the env's action masks (envs whose spec has_action_mask, e.g. Postman-v0)")
    t.add_argument("--init-policy", default=None, metavar="FILE",
                   help="start the rule actor from this policy file (for --env, or an env with the same feature and "
                   "action names; e.g. from `nsac imitate`) instead of no rules (--algo nsac)")
    t.add_argument("--config", default=None, help="TOML file of the learner's config fields (flags override it)")
    t.add_argument("--eval-episodes", type=_int_at_least(0), default=100, help="greedy evaluation episodes per seed (0 skips)")
    t.add_argument("--checkpoint-every", type=_int_at_least(0), default=0, help="save a checkpoint every U updates (0: never)")
    t.add_argument("--resume", default=None, help="continue the run saved in this folder")
    t.add_argument("--devices", type=_int_at_least(1), default=None, help="devices to shard seeds over; with fewer seeds than devices, each seed's envs are split over a device group (default: all local devices)")
    t.add_argument("--seed", type=_seed, default=0, help="base seed S0; seed i's stream depends on S0 and i only")
    t.add_argument("--out", default="runs/latest", help="output folder")
    t.add_argument("--tensorboard", default=None, metavar="DIR",
                   help="also write the training metrics as TensorBoard event files into DIR (needs tensorboardX)")
    _add_host_env_flags(t)

    e = sub.add_parser("eval", help="evaluate a policy file greedily", formatter_class=_HelpFormatter)
    e.add_argument("--policy", required=True, help="policy file (nsac-policy/1, nsac-tree/1 or nsac-qtable/1 JSON)")
    e.add_argument("--env", required=True, help="environment id")
    e.add_argument("--episodes", type=_int_at_least(1), default=100, help="episodes")
    e.add_argument("--seed", type=_seed, default=0, help="seed")
    e.add_argument("--json", action="store_true", help="print JSON")
    _add_host_env_flags(e)

    r = sub.add_parser("rules", help="print the rules of a policy file", formatter_class=_HelpFormatter)
    r.add_argument("--policy", required=True, help="policy file")
    r.add_argument("--raw", action="store_true", help="print the exact stored rules instead of the simplified form")
    r.add_argument("--states", default=None, help="state sample (.npy [N, d], or .csv one state a line) on which the "
                   "rounded thresholds must decide exactly as the stored ones; also used by --plot")
    r.add_argument("--visited", type=_int_at_least(0), default=0, help="use this many states visited by the "
                   "stochastic policy in its env as the sample (0: none, but --plot without --states uses 2000)")
    r.add_argument("--seed", type=_seed, default=0, help="seed of the --visited episodes")
    r.add_argument("--plot", default=None, help="also write region, contribution and (HVAC) setpoint plots to this folder")
    r.add_argument("--features", default=None, help="the two features of the region plot, e.g. position,velocity "
                   "(default: the two most used)")
    r.add_argument("--state", default=None, help="state of the contribution plot, comma-separated "
                   "(default: the sample state at which most rules fire)")
    r.add_argument("--fixed", default=None, help="fix the other features of the plots at this comma-separated state "
                   "instead of marginalising over the sample")

    x = sub.add_parser("explain", help="explain the decision for one state", formatter_class=_HelpFormatter)
    x.add_argument("--policy", required=True, help="policy file")
    x.add_argument("--state", required=True, help='comma-separated feature values, e.g. "0.1,0,-0.02,0.3" (write --state=-0.5,0.01 when the first is negative)')
    x.add_argument("--json", action="store_true", help="print the contract's JSON instead of words")
    x.add_argument("--mask", default=None, help='legal actions, comma-separated 0/1 per action (needed by a policy '
                   'trained with action masks), e.g. "1,1,0,1,1,0"')
    x.add_argument("--allow-unmasked", action="store_true", help="explain a masked policy with every action legal")

    ex = sub.add_parser("export", help="export a policy as a standalone Python module or JSON",
                        formatter_class=_HelpFormatter)
    ex.add_argument("--policy", required=True, help="policy file")
    ex.add_argument("--format", required=True, choices=["python", "json"], help="output format")
    ex.add_argument("--out", required=True, help="output file")

    pr = sub.add_parser("prune", help="remove rules (refitting the rest) while the greedy return stays within --max-drop",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    pr.add_argument("--policy", required=True, help="policy file")
    pr.add_argument("--env", required=True, help="environment id the returns are measured in")
    pr.add_argument("--max-drop", type=_number_at_least(0), default=0.0, help="largest allowed drop of the greedy mean return")
    pr.add_argument("--episodes", type=_int_at_least(1), default=100, help="greedy episodes per return measurement "
                    "(the same episodes each time, as `nsac eval --episodes N --seed S`); on an env with an exact "
                    "return (Blackjack-v1) that is measured instead")
    pr.add_argument("--states", type=_int_at_least(2), default=4000, help="visited states for choosing rules and refitting")
    pr.add_argument("--seed", type=_seed, default=0, help="seed of the episodes and the visited states")
    pr.add_argument("--max-block", type=_int_at_least(1), default=1, help="most rules removed per return measurement: "
                    "the block doubles after a kept removal and halves after a rejected one (for policies of "
                    "hundreds of rules, whose one-rule-per-measurement pruning takes long)")
    pr.add_argument("--candidates", type=_int_at_least(1), default=3, help="rules tried one at a time, best ranked "
                    "first, before pruning stops because none keeps the return within the bound")
    pr.add_argument("--validation-episodes", type=_int_at_least(0), default=0, help="greedy episodes, of "
                    "--validation-seed, that take no part in choosing removals: the written policy must also lose at "
                    "most --max-drop on them (the last kept policy that does is written), so the pruning does not "
                    "overfit its own episodes; 0: off. Not on an env with an exact return")
    pr.add_argument("--validation-seed", type=_seed, default=None,
                    help="seed of the validation episodes, not --seed (None: --seed + 2 mod 2^32, so that --seed + 1 "
                    "stays free for a held-out `nsac eval`)")
    pr.add_argument("--out", required=True, help="output policy file")

    from nsac_jax.cli.imitate import add_parser as add_imitate_parser

    add_imitate_parser(sub, _int_at_least, _seed, _HelpFormatter)

    s = sub.add_parser("sinergym", help="Sinergym/EnergyPlus worker environment")
    ssub = s.add_subparsers(dest="sinergym_command", required=True, parser_class=_Parser)
    setup = ssub.add_parser("setup", help="create the Sinergym/EnergyPlus worker environment")
    setup.add_argument("--python", default=None, help="Python >= 3.12 to build it with (default: found on PATH or pyenv)")
    return p


def _file_format(path) -> str | None:
    """The ``format`` field of a JSON policy file, or None when it cannot be read."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f).get("format")
    except (OSError, ValueError, AttributeError):
        return None


def _load_policy(path):
    """A rule policy (``nsac-policy/1``) or a tree policy (``nsac-tree/1``)."""
    from nsac_jax.policies.policy import PolicyFormatError, RulePolicy
    from nsac_jax.policies.tree_policy import FORMAT as TREE_FORMAT
    from nsac_jax.policies.tree_policy import TreePolicy

    try:
        return (TreePolicy if _file_format(path) == TREE_FORMAT else RulePolicy).load(path)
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


def _state_sample(args, policy):
    """(states [N, d] or None, words saying where they come from) for ``nsac rules``."""
    if args.states:
        from nsac_jax.running.visited import load_states

        try:
            return load_states(args.states, len(policy.feature_names)), f" of {args.states}"
        except ValueError as e:
            raise UsageError(f"--states: {e}") from None
    count = args.visited or (2000 if args.plot else 0)
    if not count:
        return None, ""
    import envs
    from nsac_jax.running.visited import visited_states

    if policy.env not in envs.list_envs():
        raise UsageError(f"--visited: the policy's env {policy.env!r} is not available here; pass --states instead")
    print(f"collecting {count} states visited by the stochastic policy in {policy.env} (seed {args.seed}) ...", file=sys.stderr)
    return visited_states(policy, num_states=count, seed=args.seed), f" visited by the stochastic policy in {policy.env} (seed {args.seed})"


def cmd_rules(args) -> None:
    from nsac_jax.policies.tree_policy import TreePolicy

    policy = _load_policy(args.policy)
    if isinstance(policy, TreePolicy):
        for flag in ("plot", "states", "visited"):
            if getattr(args, flag):
                raise UsageError(f"--{flag}: for rule policies only; a tree policy prints its exact thresholds")
        print(policy.rules_text(raw=args.raw))
        return
    try:
        fixed = _parse_state(args.fixed, policy) if args.fixed else None
    except UsageError as e:
        raise UsageError(str(e).replace("--state:", "--fixed:", 1)) from None
    state = _parse_state(args.state, policy) if args.state else None
    features = None
    if args.features:
        features = [f.strip() for f in args.features.split(",")]
        if len(features) != 2 or features[0] == features[1] or not set(features) <= set(policy.feature_names):
            raise UsageError(f"--features: expected two different feature names of {', '.join(policy.feature_names)}, got {args.features!r}")
    states, sample = _state_sample(args, policy)
    print(policy.rules_text(raw=args.raw, states=states, sample=sample))
    if args.plot:
        from nsac_jax.policies.plots import write_plots

        for path in write_plots(policy, args.plot, states=states, fixed=fixed, features=features, state=state):
            print(f"wrote {path}", file=sys.stderr)


def cmd_explain(args) -> None:
    from nsac_jax.policies.policy import RulePolicy

    policy = _load_policy(args.policy)
    if isinstance(policy, RulePolicy):
        policy = policy.canonical()  # the form `nsac rules` prints: the same decisions
    state = _parse_state(args.state, policy)
    mask = None
    if args.mask is not None:
        values = args.mask.split(",")
        if len(values) != len(policy.action_names) or any(v.strip() not in ("0", "1") for v in values) \
                or all(v.strip() == "0" for v in values):
            raise UsageError(f"--mask: expected {len(policy.action_names)} comma-separated 0/1 values with at least "
                             f"one 1 ({', '.join(policy.action_names)}), got {args.mask!r}")
        mask = [v.strip() == "1" for v in values]
    rule_options = {"allow_unmasked": args.allow_unmasked} if isinstance(policy, RulePolicy) else {}
    try:
        if args.json:
            print(json.dumps(policy.explain(state, mask, **rule_options), indent=2))
        else:
            print(policy.describe(state, mask, **rule_options))
    except ValueError as e:
        raise UsageError(f"nsac explain: {e}") from None


def cmd_export(args) -> None:
    from nsac_jax.policies import export, tree_policy
    from nsac_jax.util.files import write_text_atomic

    policy = _load_policy(args.policy)
    module = tree_policy if isinstance(policy, tree_policy.TreePolicy) else export
    text = module.export_python(policy) if args.format == "python" else policy.to_json() + "\n"
    write_text_atomic(args.out, text)
    print(f"wrote {args.out}")


def _load_any_policy(path):
    """A rule or tree policy, or a Q-table policy file (``nsac-qtable/1``) for ``nsac eval``."""
    from nsac_jax.baselines import qtable

    if _file_format(path) != qtable.FORMAT:
        return _load_policy(path)
    try:
        return qtable.QTablePolicy.load(path)
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"policy: {path} is not a valid {qtable.FORMAT} file ({e})") from None


def cmd_eval(args) -> None:
    from nsac_jax.running.runner import evaluate_policy_file

    result = evaluate_policy_file(_load_any_policy(args.policy), args.env, args.episodes, args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        transfer = f" (policy trained on {result['policy_env']})" if "policy_env" in result else ""
        exact = f"; exact expected return {result['exact_return']:.4f}" if "exact_return" in result else ""
        print(f"{args.env}{transfer}: mean return {result['return_mean']:.3f} +- {result['return_std']:.3f} over {result['episodes']} episodes{exact}")


def cmd_prune(args) -> None:
    from nsac_jax.running.prune import prune_policy
    from nsac_jax.running.runner import checked_spec
    from nsac_jax.util.files import write_text_atomic

    policy = _load_policy(args.policy)
    if args.validation_seed is not None and not args.validation_episodes:
        raise UsageError("--validation-seed: only with --validation-episodes N > 0")
    if args.validation_seed is not None and args.validation_seed == args.seed:
        raise UsageError(f"--validation-seed: the validation episodes must not be the pruning episodes; expected a "
                         f"seed other than --seed {args.seed}")
    if args.validation_episodes and checked_spec(policy, args.env).has_exact_return:
        raise UsageError(f"--validation-episodes: {args.env} has an exact return, which cannot overfit episodes; "
                         "leave it at 0")
    log = lambda line: print(line, file=sys.stderr)  # noqa: E731
    result = prune_policy(policy, args.env, args.max_drop, args.episodes, args.states, args.seed,
                          candidates=args.candidates, max_block=args.max_block,
                          validation_episodes=args.validation_episodes, validation_seed=args.validation_seed, log=log)
    write_text_atomic(args.out, result.policy.to_json() + "\n")
    before, after = policy.complexity()["parameters"], result.policy.complexity()["parameters"]
    print(f"wrote {args.out}: {before} -> {after} parameters, greedy return {result.original_return:.3f} -> "
          f"{result.return_mean:.3f} (bound {result.bound:.3f}; "
          f"{'exact expected return' if result.evaluation == 'exact' else f'{args.episodes} episodes, seed {args.seed}'})"
          + (f"; validation episodes {result.validation_return:.3f} (bound {result.validation_bound:.3f})"
             if args.validation_episodes else ""))


def cmd_imitate(args) -> None:
    from nsac_jax.cli.imitate import cmd_imitate as run

    run(args)


def cmd_sinergym(args) -> None:
    from envs.sinergym_setup import SinergymSetupError, setup_worker_env

    try:
        path = setup_worker_env(args.python)
    except SinergymSetupError as e:
        raise UsageError(f"nsac sinergym setup: {e}") from None
    print(f"Sinergym worker environment ready: {path}")


def main(argv=None) -> int:
    try:
        argv = _join_negative_values(sys.argv[1:] if argv is None else list(argv))
        args = build_parser(argv).parse_args(argv)
        args.explicit_flags = [a.split("=", 1)[0] for a in argv if a.startswith("--")]
        if args.command in ("train", "eval"):
            from envs import host_env

            host_env.configure(max_restarts=args.max_restarts, keep_workspaces=args.keep_workspaces)
        if args.command == "train":
            from nsac_jax.cli.train import cmd_train

            cmd_train(args)
        else:
            {"envs": cmd_envs, "rules": cmd_rules, "explain": cmd_explain, "export": cmd_export,
             "eval": cmd_eval, "prune": cmd_prune, "sinergym": cmd_sinergym, "imitate": cmd_imitate}[args.command](args)
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return 2
    except SystemExit:
        raise
    except BrokenPipeError:  # output piped into e.g. `head`, which closed early
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("nsac: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a host-callback env's worker fault: one line, its exit status
        from envs.host_env import as_fault

        fault = as_fault(e)
        if fault is None:
            raise
        print(f"nsac {args.command}: {fault}", file=sys.stderr)
        return fault.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
