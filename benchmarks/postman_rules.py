"""Hand-written rule policies of Postman's controllers: what the rule class can say, set beside what NSAC learns.

``envs.postman``'s letter-order and letter-order-detour controllers are additive rule ensembles
in disguise. :func:`controller_rules` writes them as one: per move (south, north, east, west),
letter and status (waiting: its pickup offsets; carried: its destination offsets), one rule per
tier, "the letter's status, the offset's sign toward the move" (the letter-order tier) and, for the
detour, "... within r rows and r columns" (ring r = 1 .. ``radius``). Every (tier, letter) has its
own weight ``3^rank``, ranked ring 1 letters 0..L-1, ring 2 ..., the letter-order tier last, so the
highest-ranked rule that fires outweighs all lower ones together and the policy moves toward the
controller's letter. Pickup and dropoff get one unconditional rule each (dropoff heavier): with
the env's action mask they are taken exactly where they are legal, as the controllers do. Where
the letter needs a row and a column move the rules may take either (the controllers move rows
first), so routes, and the letters met on them, can differ.

    python benchmarks/postman_rules.py [--episodes 100]

Writes ``results/policies/Postman_hand/<env>_<controller>.json`` (masked policies of Postman-v0
and Postman-Fixed-v0) and ``results/postman_rules.{json,md}``: their rows of
``benchmarks/postman_greedy.py`` beside the controllers' own.
"""

from __future__ import annotations

import envs
from benchmarks import postman_greedy
from benchmarks.bench_common import RESULTS, OneLineParser
from envs import postman
from nsac_jax.core.rule_text import Condition, Rule
from nsac_jax.policies.policy import RulePolicy

OUT = RESULTS / "policies" / "Postman_hand"
# (controller, rings of its detour tier): letter-order has none.
HAND_WRITTEN = {"letter-order": 0, "letter-order-detour": postman.DETOUR_RADIUS}
# per move: (offset axis 0 row / 1 column, sign toward the move)
MOVES = {postman.SOUTH: (0, 1), postman.NORTH: (0, -1), postman.EAST: (1, 1), postman.WEST: (1, -1)}


def _status_conditions(column: int, status: int) -> tuple[Condition, ...]:
    """The letter's status is ``status`` (waiting or carried): bounds on its status column."""
    if status == postman.WAITING:
        return (Condition(column, "<=", 0.5),)
    return (Condition(column, ">=", 0.5), Condition(column, "<=", 1.5))


def _toward(columns: tuple[int, int], axis: int, sign: int, ring: int) -> tuple[Condition, ...]:
    """The offset (row and column ``columns``) points along ``axis`` in direction ``sign``; with
    ``ring`` > 0, both of its entries are within ``ring``."""
    along, across = columns[axis], columns[1 - axis]
    first = Condition(along, ">=", 0.5) if sign > 0 else Condition(along, "<=", -0.5)
    if not ring:
        return (first,)
    bound = Condition(along, "<=", ring + 0.5) if sign > 0 else Condition(along, ">=", -ring - 0.5)
    return (first, bound, Condition(across, ">=", -ring - 0.5), Condition(across, "<=", ring + 0.5))


def controller_rules(env_id: str, controller: str) -> RulePolicy:
    """The masked rule policy of ``controller`` (a key of :data:`HAND_WRITTEN`) for ``env_id``
    (a Postman env): module docstring."""
    spec = envs.spec(env_id)
    letters = postman.num_letters_of(spec.obs_dim)
    rings = HAND_WRITTEN[controller]
    tiers = list(range(1, rings + 1)) + [0]   # ring 1, ..., ring R, then the letter-order tier
    ranks = len(tiers) * letters
    actions: list[list[Rule]] = [[] for _ in spec.action_names]
    for move, (axis, sign) in MOVES.items():
        for t, ring in enumerate(tiers):
            for i in range(letters):
                weight = 3.0 ** (ranks - 1 - (t * letters + i))
                status_column = 2 + 5 * i
                for status, columns in ((postman.WAITING, (3 + 5 * i, 4 + 5 * i)),
                                        (postman.CARRIED, (5 + 5 * i, 6 + 5 * i))):
                    conditions = _status_conditions(status_column, status) + _toward(columns, axis, sign, ring)
                    actions[move].append(Rule(weight, conditions))
    actions[postman.PICKUP] = [Rule(3.0**ranks, ())]
    actions[postman.DROPOFF] = [Rule(2 * 3.0**ranks, ())]
    return RulePolicy(env_id, spec.feature_names, spec.action_names, actions, action_mask=True)


def main() -> None:
    parser = OneLineParser(description=__doc__.split("\n\n")[0])
    postman_greedy.add_run_flags(parser, RESULTS / "postman_rules.json")
    args = postman_greedy.parse_run_flags(parser)
    items = []
    for env_id in postman_greedy.POSTMAN_IDS:
        for name in HAND_WRITTEN:
            path = OUT / f"{env_id}_{name}.json"
            controller_rules(env_id, name).save(path)
            items += [postman_greedy.ControllerRun(name, env_id), path]
    postman_greedy.measure_all(items, args.episodes, args.out)


if __name__ == "__main__":
    main()
