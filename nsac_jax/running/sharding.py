"""The seed axis of a vmapped training run sharded over devices and hosts with ``jax.sharding``.

A :class:`SeedPlan` lays ``num_seeds`` independent runs (seeds, or seeds x grid points of a sweep)
along one mesh axis ``"seeds"`` of ``D`` devices per process. Every vmapped function runs as
``jax.jit(jax.shard_map(jax.vmap(f), mesh, P("seeds"), P("seeds")))``: each device computes
``jax.vmap(f)`` on its own block of ``padded / devices`` runs and nothing crosses devices, so a
seed's numbers are those of a one-device ``jax.vmap`` over a batch of that per-device size.

* Padding: a run count that is not a multiple of the device count is padded with copies of
  existing runs (row ``i`` of the padded batch is run ``i % num_seeds``); the copies are computed
  and dropped by :meth:`SeedPlan.gather`.
* Fewer seeds than devices (one process): the mesh is 2-D, ``("seeds", "envs")`` of shape
  ``(num_seeds, G)``, G the largest divisor of ``num_envs`` with ``num_seeds * G <= D``. The
  shard_map is manual over "seeds" only; inside, :func:`nsac_jax.util.mesh.constrain_envs` (called by the rollout)
  lays the environment axis over "envs", and XLA's SPMD partitioner splits the env steps and turns
  the update's sums over samples into all-reduces. That changes the order of float additions, so
  a seed's numbers drift from a one-device run at the float32 rounding level (measured in
  ``tests/test_sharding.py``); with ``G = 1`` nothing changes.
* ``pmap`` is not used (it hung on this machine kind with jax 0.10.2); ``jit`` with
  ``NamedSharding`` in/out shardings also works on jax 0.11.2 but leaves the partitioning to
  XLA's SPMD partitioner, while ``shard_map`` states that every device computes alone.
* Multi-host: :func:`initialize_distributed` calls ``jax.distributed.initialize`` from the
  environment (``NSAC_COORDINATOR=host:port``, ``NSAC_NUM_PROCESSES``, ``NSAC_PROCESS_ID``); the
  mesh then holds ``D`` devices of every process, each process computes the seeds on its own
  devices (:meth:`SeedPlan.local_seeds`), and :meth:`SeedPlan.gather` brings all seeds to every
  process (``process_allgather``) so process 0 can write the merged summary.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from nsac_jax.util.errors import UsageError
from nsac_jax.util.mesh import AXIS, ENV_AXIS

ENV_COORDINATOR, ENV_NUM_PROCESSES, ENV_PROCESS_ID = "NSAC_COORDINATOR", "NSAC_NUM_PROCESSES", "NSAC_PROCESS_ID"


def initialize_distributed() -> bool:
    """``jax.distributed.initialize`` from ``NSAC_COORDINATOR`` / ``NSAC_NUM_PROCESSES`` /
    ``NSAC_PROCESS_ID`` when the first is set (before any other JAX call). -> whether distributed."""
    address = os.environ.get(ENV_COORDINATOR)
    if not address:
        return False
    if jax.distributed.is_initialized():
        return True
    try:
        num, pid = int(os.environ[ENV_NUM_PROCESSES]), int(os.environ[ENV_PROCESS_ID])
    except (KeyError, ValueError):
        raise UsageError(f"{ENV_COORDINATOR} is set: {ENV_NUM_PROCESSES} and {ENV_PROCESS_ID} must be integers too") from None
    if not 0 <= pid < num:
        raise UsageError(f"{ENV_PROCESS_ID}: expected an integer in [0, {num - 1}], got {pid}")
    jax.distributed.initialize(coordinator_address=address, num_processes=num, process_id=pid,
                               initialization_timeout=int(os.environ.get("NSAC_DISTRIBUTED_TIMEOUT", "120")))
    return True


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


@dataclasses.dataclass(frozen=True)
class SeedPlan:
    """``num_seeds`` runs padded to ``padded`` rows over the device ``mesh`` of axes
    ("seeds", "envs"): seeds split over the first, each seed's environments over the second."""

    mesh: Mesh
    num_seeds: int
    padded: int

    @property
    def num_devices(self) -> int:
        return self.mesh.devices.size

    @property
    def env_devices(self) -> int:
        """Devices sharing one seed's environments (1 unless seeds are fewer than devices)."""
        return self.mesh.shape[ENV_AXIS]

    @property
    def devices(self) -> list:
        return list(self.mesh.devices.flat)

    @property
    def per_device(self) -> int:
        """Runs computed per device group of the "seeds" axis."""
        return self.padded // self.mesh.shape[AXIS]

    @property
    def sharding(self) -> NamedSharding:
        return NamedSharding(self.mesh, P(AXIS))

    @property
    def is_main(self) -> bool:
        return jax.process_index() == 0

    def local_seeds(self) -> list[int]:
        """Seeds (< num_seeds, no padding copies) computed on this process's devices."""
        rows = set()
        for index in self.sharding.addressable_devices_indices_map((self.padded,)).values():
            rows.update(range(self.padded)[index[0]])
        return sorted(r for r in rows if r < self.num_seeds)

    def pad(self, tree):
        """Host pytree with a leading axis of ``num_seeds`` -> ``padded`` rows (row i = run i % n)."""
        rows = np.arange(self.padded) % self.num_seeds
        return jax.tree.map(lambda x: x[rows], tree)

    def put(self, tree):
        """Pad a host pytree ([num_seeds, ...] leaves, typed PRNG keys allowed) and lay it out over
        the mesh (each process supplies the rows of its own devices)."""
        tree = self.pad(tree)

        def one(x):
            data = np.asarray(jax.random.key_data(x)) if _is_key(x) else np.asarray(x)
            arr = jax.make_array_from_callback(data.shape, self.sharding, lambda index: data[index])
            return jax.random.wrap_key_data(arr, impl=jax.random.key_impl(x)) if _is_key(x) else arr

        return jax.tree.map(one, tree)

    def gather(self, tree):
        """Sharded pytree -> host: numpy leaves (typed keys as key arrays), padding dropped, all
        seeds on every process."""
        def one(x):
            data = jax.random.key_data(x) if _is_key(x) else x
            if jax.process_count() > 1 and not data.is_fully_addressable:
                from jax.experimental import multihost_utils

                host = np.asarray(multihost_utils.process_allgather(data, tiled=True))
            else:
                host = np.asarray(jax.device_get(data))
            host = host[: self.num_seeds]
            return jax.random.wrap_key_data(jnp.asarray(host), impl=jax.random.key_impl(x)) if _is_key(x) else host

        return jax.tree.map(one, tree)

    def vmapped(self, fn, shared: int = 0):
        """``jax.vmap(fn)`` over the seed axis, each device group on its own block (jitted
        shard_map, manual over "seeds"; "envs" is left to the SPMD partitioner). The last
        ``shared`` arguments are the same for every run (from :meth:`put_shared`): not mapped,
        so not batched inside ``fn``."""

        def blocks(*args):
            mapped = len(args) - shared
            return jax.shard_map(jax.vmap(fn, in_axes=(0,) * mapped + (None,) * shared), mesh=self.mesh,
                                 in_specs=(P(AXIS),) * mapped + (P(),) * shared, out_specs=P(AXIS),
                                 axis_names={AXIS}, check_vma=False)(*args)

        return jax.jit(blocks)

    def compile(self, fn, *args, shared: int = 0):
        """AOT-compiled :meth:`vmapped` ``fn`` for sharded ``args`` (from :meth:`put`, the last
        ``shared`` from :meth:`put_shared`)."""
        return self.vmapped(fn, shared).lower(*args).compile()

    def put_shared(self, value):
        """A host value the same for every run (e.g. the index of a chunk's first update), on every
        device of the mesh (each process supplies its own copy)."""
        data = np.asarray(value)
        return jax.make_array_from_callback(data.shape, NamedSharding(self.mesh, P()), lambda index: data[index])

    def map(self, fn, *host_args):
        """Run ``fn`` vmapped and sharded over host pytrees with [num_seeds] leading axes; -> host."""
        args = tuple(self.put(a) for a in host_args)
        return self.gather(self.vmapped(fn)(*args))


@dataclasses.dataclass(frozen=True)
class SequentialPlan:
    """Seeds run one after another on the host (no vmap over seeds): for envs stepped through a
    host callback (``sinergym:``), whose worker pool is batched over envs but not over seeds.
    Same interface as :class:`SeedPlan`; every value stays a host pytree with a seed axis."""

    num_seeds: int
    num_devices: int = 1
    env_devices: int = 1
    is_main: bool = True

    @property
    def devices(self) -> list:
        return jax.local_devices()[:1]

    def local_seeds(self) -> list[int]:
        return list(range(self.num_seeds))

    def put(self, tree):
        return tree

    def gather(self, tree):
        return jax.tree.map(lambda x: x if _is_key(x) else np.asarray(x), tree)

    def compile(self, fn, *args, shared: int = 0):
        """``fn`` jitted once and applied to each seed's slice in turn (the last ``shared``
        arguments passed whole to each); results stacked."""
        jitted = jax.jit(fn)

        def run(*inputs):
            batched, common = inputs[:len(inputs) - shared], inputs[len(inputs) - shared:]
            outs = [jitted(*jax.tree.map(lambda x: x[i], batched), *common) for i in range(self.num_seeds)]
            return jax.tree.map(lambda *leaves: jnp.stack(leaves), *outs)

        return run

    def put_shared(self, value):
        return value

    def map(self, fn, *host_args):
        return self.gather(self.compile(fn)(*host_args))


def plan_seeds(num_seeds: int, devices: int | None = None, host_bound: bool = False,
               num_envs: int = 1) -> SeedPlan | SequentialPlan:
    """The plan for ``num_seeds`` runs of ``num_envs`` environments each on ``devices`` local
    devices per process (default all; UsageError beyond what there is). One process with fewer
    seeds than devices gives each seed a group of devices that split its environments (module
    docstring). ``host_bound`` envs (host callbacks) get a :class:`SequentialPlan` instead."""
    if host_bound:
        return SequentialPlan(num_seeds)
    local = jax.local_devices()
    if devices is None:
        devices = len(local)
    if not 1 <= devices <= len(local):
        raise UsageError(f"--devices: expected an integer in [1, {len(local)}] (local devices), got {devices}")
    env_devices = 1
    if jax.process_count() == 1 and num_seeds < devices:
        env_devices = max(g for g in range(1, devices // num_seeds + 1) if num_envs % g == 0)
        devices = num_seeds * env_devices
    per_process = {}
    for d in jax.devices():
        per_process.setdefault(d.process_index, []).append(d)
    chosen = [d for p in sorted(per_process) for d in sorted(per_process[p], key=lambda d: d.id)[:devices]]
    seed_groups = len(chosen) // env_devices
    padded = -(-num_seeds // seed_groups) * seed_groups
    mesh = Mesh(np.array(chosen).reshape(seed_groups, env_devices), (AXIS, ENV_AXIS))
    return SeedPlan(mesh, num_seeds, padded)
