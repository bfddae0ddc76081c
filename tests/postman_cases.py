"""Pure-Python reading of ``envs.postman``'s controllers, shared by the Postman tests."""

from __future__ import annotations

from envs import postman

MOVE_OF = {(0, 1): postman.SOUTH, (0, -1): postman.NORTH, (1, 1): postman.EAST, (1, -1): postman.WEST}


def reference_choice(obs, controller: str):
    """``controller`` (a key of ``envs.postman.CONTROLLERS``) on one observation (a list) ->
    (action, the chosen letter's next-cell offset, None where a letter is handed here)."""
    letters = [obs[2 + 5 * i: 7 + 5 * i] for i in range(postman.num_letters_of(len(obs)))]
    targets = [(status, (pr, pc) if status == 0 else (dr, dc)) for status, pr, pc, dr, dc in letters]
    if any(s == 1 and t == (0, 0) for s, t in targets):
        return postman.DROPOFF, None
    if any(s == 0 and t == (0, 0) for s, t in targets):
        return postman.PICKUP, None
    open_ = [i for i, (s, t) in enumerate(targets) if s != 2]
    chosen = open_[0]
    if controller == "nearest-letter":
        chosen = min(open_, key=lambda i: (abs(targets[i][1][0]) + abs(targets[i][1][1]), i))
    elif controller == "letter-order-detour":
        ring, first = min((max(abs(targets[i][1][0]), abs(targets[i][1][1])), i) for i in open_)
        chosen = first if ring <= postman.DETOUR_RADIUS else open_[0]
    dr, dc = offset = targets[chosen][1]
    action = postman.SOUTH if dr > 0 else postman.NORTH if dr < 0 else postman.EAST if dc > 0 else postman.WEST
    return action, offset
