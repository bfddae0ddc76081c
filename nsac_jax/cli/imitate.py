"""``nsac imitate``: fit a rule policy to an existing controller (``nsac_jax.learning.imitate``)
and write it as a policy file, e.g. to start ``nsac train --init-policy`` from."""

from __future__ import annotations

from nsac_jax.util.errors import UsageError


def add_parser(sub, int_at_least, seed, formatter) -> None:
    """The ``imitate`` subcommand's flags on the ``nsac`` subparsers ``sub``."""
    m = sub.add_parser("imitate", help="fit a rule policy to a controller's actions on the states it visits",
                       formatter_class=formatter)
    m.add_argument("--env", required=True, help="environment id the controller runs in")
    m.add_argument("--controller", required=True, help="rbc (the HVAC seasonal-setpoint controller, "
                   "envs.hvac.rule_based_controller), letter-order, letter-order-detour or nearest-letter (Postman: "
                   "letters in index order, near ones first, or nearest first; envs.postman.CONTROLLERS), constant:K (action index or name K) or a policy file")
    m.add_argument("--out", required=True, help="output policy file")
    m.add_argument("--rules", type=int_at_least(1), default=12, help="rules per action")
    m.add_argument("--max-conditions", type=int_at_least(1), default=3, help="conditions per rule")
    m.add_argument("--exclude", default="", help="comma-separated features the rules may not test "
                   "(e.g. heating_setpoint,cooling_setpoint: the controller's previous action)")
    m.add_argument("--features", default="", help="comma-separated features the rules may test, all others "
                   "excluded (e.g. month,day_of_month,hour: what the RBC reads; the fit is then exact)")
    m.add_argument("--num-envs", type=int_at_least(1), default=1, help="envs the controller runs in")
    m.add_argument("--steps", type=int_at_least(1), default=None, help="steps per env (default: the env's episode length)")
    m.add_argument("--max-states", type=int_at_least(1), default=8192, help="visited states (evenly spaced) the rules are fitted on")
    m.add_argument("--seed", type=seed, default=0, help="seed of the controller's episodes")
    m.add_argument("--action-mask", action="store_true", help="the policy runs with the env's action masks (as "
                   "nsac train --action-mask): fitted over legal actions only, and its file says so")


def cmd_imitate(args) -> None:
    import envs
    from nsac_jax.learning.imitate import imitate

    if not envs.is_known(args.env):
        raise UsageError(f"--env: {envs.unknown_message(args.env)}")
    if envs.spec(args.env).host_bound:
        raise UsageError(f"--env: imitate runs the controller in a jitted scan; {args.env} is host-bound "
                         "(imitate on a surrogate with the same names, e.g. HVAC-1Zone-v0)")
    exclude = tuple(name.strip() for name in args.exclude.split(",") if name.strip())
    if args.features:
        keep = {name.strip() for name in args.features.split(",")}
        unknown = keep - set(envs.spec(args.env).feature_names)
        if unknown:
            raise UsageError(f"--features: {sorted(unknown)} are not features of {args.env}")
        exclude += tuple(name for name in envs.spec(args.env).feature_names if name not in keep)
    try:
        result = imitate(args.env, args.controller, args.rules, args.max_conditions, args.num_envs, args.steps,
                         args.seed, exclude=exclude, max_states=args.max_states, action_mask=args.action_mask)
    except ValueError as e:
        raise UsageError(str(e)) from None
    result.policy.save(args.out)
    size = result.policy.complexity()
    print(f"wrote {args.out}: {size['rules']} rules, {size['parameters']} parameters; greedy action equals the "
          f"controller's on {result.agreement:.2%} of {len(result.actions)} visited states")
