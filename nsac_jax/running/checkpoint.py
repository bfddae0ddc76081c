"""Checkpoints of a (vmapped) training state: flax msgpack payload + a JSON manifest with its
SHA-256, written atomically (payload first, manifest last: a checkpoint without a manifest, or
whose payload does not match the checksum, is incomplete and skipped). Never pickle.

Layout: ``DIR/checkpoints/ckpt_{update:08d}.msgpack`` and ``.json``; the last ``KEEP`` stay.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from nsac_jax.util.files import write_bytes_atomic, write_json_atomic

KEEP = 2
FORMAT = "nsac-checkpoint/1"


def _is_key(leaf) -> bool:
    return isinstance(leaf, jax.Array) and jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key)


def _fields_state_dict(node) -> dict:
    return {f.name: serialization.to_state_dict(getattr(node, f.name)) for f in dataclasses.fields(node)}


def _fields_from_state_dict(node, state: dict):
    return dataclasses.replace(node, **{f.name: serialization.from_state_dict(getattr(node, f.name), state[f.name])
                                        for f in dataclasses.fields(node)})


def _register_dataclasses(tree) -> None:
    """Let flax's state dicts take every dataclass node of ``tree`` by its fields: flax structs are
    registered already, other libraries' pytree dataclasses (flashbax's buffer states, chex
    dataclasses: Rainbow's and SAC's replay) are not, and msgpack refused them."""
    if dataclasses.is_dataclass(tree) and not isinstance(tree, type):
        try:
            serialization.register_serialization_state(type(tree), _fields_state_dict, _fields_from_state_dict)
        except ValueError:  # registered already (a flax struct, or an earlier checkpoint)
            pass
        children = [getattr(tree, f.name) for f in dataclasses.fields(tree)]
    elif isinstance(tree, dict):
        children = list(tree.values())
    elif isinstance(tree, (list, tuple)):
        children = list(tree)
    else:
        return
    for child in children:
        _register_dataclasses(child)


def _plain(tree):
    """Typed PRNG keys -> their uint32 data, everything else to numpy (every dataclass node registered
    with flax's serialization)."""
    _register_dataclasses(tree)
    return jax.tree.map(lambda x: np.asarray(jax.random.key_data(x)) if _is_key(x) else np.asarray(x), tree)


def save(directory: str | Path, update: int, payload: dict[str, Any], manifest: dict[str, Any]) -> Path:
    """Write checkpoint ``update`` (``payload``: pytrees of arrays; ``manifest``: JSON-able facts)."""
    folder = Path(directory) / "checkpoints"
    data = serialization.msgpack_serialize(serialization.to_state_dict(_plain(payload)))
    stem = folder / f"ckpt_{update:08d}"
    write_bytes_atomic(stem.with_suffix(".msgpack"), data)
    write_json_atomic(stem.with_suffix(".json"), {
        "format": FORMAT, "update": update, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data), **manifest,
    })
    for old in sorted(folder.glob("ckpt_*.json"))[:-KEEP]:
        old.with_suffix(".msgpack").unlink(missing_ok=True)
        old.unlink(missing_ok=True)
    return stem


def latest_valid(directory: str | Path, log=lambda msg: None) -> tuple[dict, bytes] | None:
    """The newest checkpoint whose manifest parses and whose payload matches its checksum:
    (manifest, payload bytes), or None. Corrupt or torn ones are reported through ``log``."""
    folder = Path(directory) / "checkpoints"
    for manifest_path in sorted(folder.glob("ckpt_*.json"), reverse=True):
        try:
            manifest = json.loads(manifest_path.read_text())
            data = manifest_path.with_suffix(".msgpack").read_bytes()
        except (OSError, json.JSONDecodeError) as e:
            log(f"skipping checkpoint {manifest_path.name}: unreadable ({e})")
            continue
        if manifest.get("format") != FORMAT or hashlib.sha256(data).hexdigest() != manifest.get("sha256"):
            log(f"skipping checkpoint {manifest_path.name}: checksum mismatch (corrupt or incomplete)")
            continue
        return manifest, data
    return None


def restore(template_state: Any, data: bytes) -> tuple[Any, dict[str, np.ndarray]]:
    """Rebuild ``(state, metrics)`` saved by ``save({"state": ..., "metrics": ...})``; the state
    on the structure of ``template_state`` (typed keys restored), metrics as numpy arrays."""
    raw = serialization.msgpack_restore(data)
    plain = serialization.from_state_dict(_plain(template_state), raw["state"])

    def back(t, x):
        if _is_key(t):
            return jax.random.wrap_key_data(jnp.asarray(x))
        if np.shape(x) != np.shape(t):
            raise ValueError(f"checkpoint: array of shape {np.shape(x)} where the config needs {np.shape(t)}")
        return jnp.asarray(x, dtype=np.asarray(t).dtype)

    state = jax.tree.map(back, template_state, plain, is_leaf=_is_key)
    return state, {k: np.asarray(v) for k, v in raw.get("metrics", {}).items()}
