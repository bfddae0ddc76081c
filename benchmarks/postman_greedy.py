"""Where a rule policy's greedy return on Postman falls short of the optimum: cycles, wasted actions, routes.

Postman is deterministic and its observation is a function of (postman cell, letter statuses) on
an episode's layout, so a greedy (deterministic) policy that meets the same (cell, statuses) twice
in an episode repeats the same loop until the time limit. This script runs each policy file's
greedy and sampled (softmax) policy on the same episodes (reset keys ``PRNGKey(i)``, i < episodes)
of the file's env (Postman-v0 or Postman-Fixed-v0), with the env's action mask where the policy was
trained with it (its file says so) and every action legal where not, and counts per policy:

- the greedy and sampled mean returns;
- the episodes whose greedy run revisits a (cell, statuses) state before it ends (a cycle), and
  their mean return;
- the greedy steps whose top legal logit is tied (where the tie rule, lowest index, decides);
- the greedy run's wasted actions: pickups and dropoffs that fail (-10 each) and moves into the
  grid's edge (the cell does not change, -1);
- the greedy episodes that deliver every letter, and their mean gap to those episodes' optimum.
  Such an episode's return is ``20 L`` minus its steps minus 9 per failed action, so where it wastes
  no action the gap is the extra length of its route alone.

Beside policy files it runs ``--controllers`` (``envs.postman.CONTROLLERS``: letter-order,
letter-order-detour, nearest-letter)
on each Postman env: the hand-written references a rule policy can be set against (deterministic, so
their sampled run is the greedy one; they never try an illegal action, so no mask is needed).

    python benchmarks/postman_greedy.py [--policies FILE...] [--controllers NAME...] [--episodes 100]

Writes ``results/postman_greedy.json`` and ``results/postman_greedy.md``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks.bench_common import RESULTS, OneLineParser, repo_relative
from envs import postman
from nsac_jax.policies.policy import PolicyFormatError, RulePolicy
from nsac_jax.util.files import write_json_atomic, write_text_atomic

POSTMAN_IDS = ("Postman-v0", "Postman-Fixed-v0")
DEFAULT_POLICIES = sorted((RESULTS / "policies" / "Postman-v0_masked").glob("policy_seed*.json"))


@jax.jit
def _step(state: postman.EnvState, action: jax.Array, params: postman.EnvParams):
    """The env's own step (no auto-reset) on a batch: states [E], actions [E] -> (states, rewards [E],
    done [E], observations [E, d], masks [E, 6])."""
    obs, state, reward, done, info = jax.vmap(postman.Postman().step_env, in_axes=(None, 0, 0, None))(
        jax.random.PRNGKey(0), state, action, params)  # deterministic: the key is unused
    return state, reward, done, obs, info["final_action_mask"]


def _observe(state: postman.EnvState, params: postman.EnvParams):
    """Observations [E, d] and action masks [E, 6] of a batch of states."""
    env = postman.Postman()
    return jax.vmap(env.get_obs)(state), jax.vmap(env.action_mask, in_axes=(0, None))(state, params)


def start_states(params: postman.EnvParams, episodes: int) -> postman.EnvState:
    """The first states of episodes ``0..episodes-1`` (reset keys ``PRNGKey(i)``), batched [E]."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(episodes))
    return jax.vmap(postman.Postman().reset_env, in_axes=(0, None))(keys, params)[1]


@dataclasses.dataclass(frozen=True)
class ControllerRun:
    """A controller of ``envs.postman.CONTROLLERS`` in a policy's place in :func:`run`: its
    ``act``, a ``sample`` that is the same, and one-hot logits (never tied)."""

    name: str
    env: str
    action_mask = False

    def act(self, obs: np.ndarray, legal=None) -> np.ndarray:
        return np.asarray(postman.CONTROLLERS[self.name](jnp.asarray(obs), postman.num_letters_of(obs.shape[-1])))

    def masked_logits(self, obs: np.ndarray, legal=None) -> np.ndarray:
        return np.eye(len(postman.ACTION_NAMES))[self.act(obs)]

    def sample(self, obs: np.ndarray, rng, legal=None) -> np.ndarray:
        return self.act(obs)


def run(policy: RulePolicy | ControllerRun, params: postman.EnvParams, state: postman.EnvState, greedy: bool,
        rng: np.random.Generator) -> dict:
    """One episode of ``policy`` (greedy or sampled from ``rng``) from each start state [E], with the
    action mask if the policy was trained with it -> returns [E], cycled [E] bool, delivered [E] bool
    (every letter), failed pickups and dropoffs, moves into the edge, and the greedy steps with a
    tied top logit and all greedy steps (0 when sampled)."""
    episodes = state.status.shape[0]
    obs, mask = _observe(state, params)
    returns = np.zeros(episodes)
    active = np.ones(episodes, bool)
    cycled = np.zeros(episodes, bool)
    seen = [set() for _ in range(episodes)]
    tied = steps = failed = edge = 0
    cells = params.grid_size * params.grid_size
    for _ in range(params.max_steps):
        key = (np.asarray(state.pos) @ np.array([params.grid_size, 1])
               + cells * (np.asarray(state.status) @ 3 ** np.arange(params.num_letters)))
        for i in np.flatnonzero(active):
            cycled[i] |= key[i] in seen[i]
            seen[i].add(key[i])
        legal = np.asarray(mask) if policy.action_mask else None  # trained without masks: all legal, as in training
        if greedy:
            logits = policy.masked_logits(np.asarray(obs), legal)
            tied += int(np.sum(((logits >= logits.max(axis=1, keepdims=True)).sum(axis=1) > 1) & active))
            steps += int(active.sum())
            action = policy.act(np.asarray(obs), legal)
        else:
            action = policy.sample(np.asarray(obs), rng, legal)
        before = np.asarray(state.pos)
        state, reward, done, obs, mask = _step(state, jnp.asarray(action, jnp.int32), params)
        failed += int(np.sum((np.asarray(reward) == -10) & active))
        edge += int(np.sum((action < postman.PICKUP) & np.all(np.asarray(state.pos) == before, axis=1) & active))
        returns += np.where(active, np.asarray(reward), 0.0)
        active &= ~np.asarray(done)
        if not active.any():
            break
    delivered = np.all(np.asarray(state.status) == postman.DELIVERED, axis=1)
    return {"returns": returns, "cycled": cycled, "delivered": delivered, "failed": failed, "edge": edge,
            "tied": tied, "steps": steps}


def measure(path: Path | ControllerRun, episodes: int) -> dict:
    """The figures of one policy file or controller on ``episodes`` layouts (module docstring)."""
    policy = path if isinstance(path, ControllerRun) else RulePolicy.load(path)
    _, params = envs.make(policy.env)
    state = start_states(params, episodes)
    greedy = run(policy, params, state, True, np.random.default_rng(0))
    sampled = run(policy, params, state, False, np.random.default_rng(0))
    cycles, delivered = greedy["cycled"], greedy["delivered"]
    optimal = np.asarray(postman.optimal_values(params, state))
    return {
        "policy": f"controller {policy.name}" if isinstance(policy, ControllerRun) else repo_relative(path),
        "env": policy.env, "episodes": episodes,
        "masked": None if isinstance(policy, ControllerRun) else policy.action_mask,  # a controller needs no mask
        "optimal_return": float(optimal.mean()),
        "greedy_return": float(greedy["returns"].mean()), "sampled_return": float(sampled["returns"].mean()),
        "greedy_cycle_episodes": int(cycles.sum()),
        "greedy_cycle_return": float(greedy["returns"][cycles].mean()) if cycles.any() else None,
        "greedy_no_cycle_return": float(greedy["returns"][~cycles].mean()) if (~cycles).any() else None,
        "greedy_tied_steps": greedy["tied"], "greedy_steps": greedy["steps"],
        "greedy_failed_actions": greedy["failed"], "greedy_edge_moves": greedy["edge"],
        "greedy_delivered_episodes": int(delivered.sum()),
        "greedy_delivered_gap": float((optimal - greedy["returns"])[delivered].mean()) if delivered.any() else None,
    }


def _fmt(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def report(rows: list[dict]) -> str:
    lines = ["# Postman: where the greedy NSAC policies fall short", "",
             "Generated by `benchmarks/postman_greedy.py`: the greedy and sampled policy of each file on the same "
             f"{rows[0]['episodes']} episodes (reset keys 0..{rows[0]['episodes'] - 1}), with the action mask where "
             "the policy was trained with it (masked: yes), every action legal where not; "
             "optimal: the exact optimal return of those episodes (`envs.postman.optimal_values`). A cycle: the "
             "greedy run meets the same (cell, letter statuses) twice, so it repeats that loop until the time limit. "
             "Wasted: failed pickups and dropoffs (-10 each), moves into the edge. Delivered: greedy episodes that "
             "deliver every letter, and their mean gap to the optimum (without wasted actions: extra route length).",
             "", "| policy | env | masked | optimal | greedy | sampled | greedy episodes with a cycle | their greedy "
             "return | greedy return without a cycle | greedy steps with a tied top logit | failed pickups and "
             "dropoffs | edge moves | delivered | their gap to the optimum |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        f = _fmt
        lines.append(f"| `{r['policy']}` | {r['env']} | {'—' if r['masked'] is None else 'yes' if r['masked'] else 'no'} | {f(r['optimal_return'])} | "
                     f"{f(r['greedy_return'])} | {f(r['sampled_return'])} | "
                     f"{r['greedy_cycle_episodes']} / {r['episodes']} | {f(r['greedy_cycle_return'])} | "
                     f"{f(r['greedy_no_cycle_return'])} | {r['greedy_tied_steps']} / {r['greedy_steps']} | "
                     f"{r['greedy_failed_actions']} | {r['greedy_edge_moves']} | "
                     f"{r['greedy_delivered_episodes']} / {r['episodes']} | {f(r['greedy_delivered_gap'])} |")
    return "\n".join(lines) + "\n"


def add_run_flags(parser: OneLineParser, default_out: Path) -> None:
    """``--episodes`` and ``--out``, as this script and ``postman_rules.py`` take them."""
    parser.add_argument("--episodes", type=int, default=100, help="layouts per policy (default 100)")
    parser.add_argument("--out", type=Path, default=default_out,
                        help="JSON file of the figures; the table goes beside it as .md")


def parse_run_flags(parser: OneLineParser):
    """The parsed arguments, ``--episodes`` refused with one line below 1."""
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes: expected an integer >= 1, got {args.episodes}")
    return args


def measure_all(items: list, episodes: int, out: Path) -> None:
    """:func:`measure` each policy file or controller run, printing each row as it comes, then
    write ``out`` (JSON) and the table beside it (.md)."""
    rows = []
    for item in items:
        rows.append(measure(item, episodes))
        print(json.dumps(rows[-1]), flush=True)
    write_json_atomic(out, {"rows": rows})
    write_text_atomic(out.with_suffix(".md"), report(rows))
    print(report(rows))


def main() -> None:
    parser = OneLineParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policies", nargs="+", type=Path, default=DEFAULT_POLICIES,
                        help="NSAC policy files of Postman-v0 or Postman-Fixed-v0 (default: "
                             "results/policies/Postman-v0_masked)")
    parser.add_argument("--controllers", nargs="*", default=[], choices=sorted(postman.CONTROLLERS),
                        help="hand-written controllers to run on each of " + ", ".join(POSTMAN_IDS))
    add_run_flags(parser, RESULTS / "postman_greedy.json")
    args = parse_run_flags(parser)
    if not args.policies:
        parser.error("--policies: no policy files given (and none in results/policies/Postman-v0_masked)")
    for path in args.policies:
        if not path.is_file():
            parser.error(f"--policies: no such file {path}")
        try:
            env = RulePolicy.load(path).env
        except PolicyFormatError as err:
            parser.error(f"--policies: {err}")
        if env not in POSTMAN_IDS:
            parser.error(f"--policies: {path} is a policy of {env}; expected one of {', '.join(POSTMAN_IDS)}")
    controllers = [ControllerRun(name, env) for name in args.controllers for env in POSTMAN_IDS]
    measure_all(controllers + args.policies, args.episodes, args.out)


if __name__ == "__main__":
    main()
