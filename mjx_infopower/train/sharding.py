"""Seeds spread over devices and hosts: a 1-D `jax.sharding.Mesh` over a "seed" axis.

Every leaf of the vmapped `RunState` (and of the per-seed inputs and outputs) has the seed axis
first, so one `NamedSharding(mesh, P("seed"))` places seed i on device i // (seeds / devices).
The programs are `jax.shard_map`s over that axis: each device runs `vmap` over its own seeds, so
there is no cross-device communication (seeds are independent) whatever the body does. Under plain
`jit` with these shardings, XLA's partitioner had to split the vmapped program itself, and ops
that index the seed axis (the looped convs of `conv_impl="seedloop"`, the grouped convs of
`"lax"`) came out with all-gathers, all-to-alls and collective permutes (twenty-seventh session,
2 forced CPU devices; tests/test_sharding.py checks the compiled program has none).
Over several hosts, `jax.distributed.initialize` makes `jax.devices()` global and the same mesh
spans all hosts (multi-controller JAX: every process runs this same program).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "seed"


def maybe_initialize_distributed(cfg) -> None:
  """Calls `jax.distributed.initialize` when `cfg.distributed` (arguments left out auto-detect),
  once per process: a sweep's later runs (and a caller that initialised first) find it done."""
  if not cfg.distributed or jax.distributed.is_initialized():
    return
  kwargs = {}
  if cfg.coordinator_address:
    kwargs["coordinator_address"] = cfg.coordinator_address
  if cfg.num_processes:
    kwargs["num_processes"] = cfg.num_processes
  if cfg.process_id >= 0:
    kwargs["process_id"] = cfg.process_id
  jax.distributed.initialize(**kwargs)


def make_mesh(num_seeds: int, devices=None) -> Mesh:
  """Mesh over the most devices that divide `num_seeds` evenly (all of them when they do).

  With several processes every device must be used (each host runs its share), so there the seed
  count must be a multiple of the global device count.
  """
  devices = list(jax.devices() if devices is None else devices)
  n = len(devices)
  if jax.process_count() > 1 and num_seeds % n:
    raise ValueError(f"{num_seeds} seeds do not divide evenly over the {n} devices of "
                     f"{jax.process_count()} processes; use a multiple of {n}")
  while num_seeds % n:
    n -= 1
  return Mesh(np.asarray(devices[:n]), (AXIS,))


def seed_sharding(mesh: Mesh) -> NamedSharding:
  """Leading (seed) axis split over the mesh, everything else replicated within a device."""
  return NamedSharding(mesh, PartitionSpec(AXIS))


def put(tree, sharding: NamedSharding):
  """Host arrays (the same on every process) -> global arrays sharded on their leading axis."""
  def one(x):
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])
  return jax.tree.map(one, tree)


def replicate(tree, mesh: Mesh):
  """Arrays the same for every seed (the distractor videos) -> one copy on every device of `mesh`.
  An array already placed that way is returned as it is, so replicating twice copies nothing (on a
  GPU every `put` would be a new device buffer), and an array on one device of the mesh stays that
  device's copy."""
  rep = NamedSharding(mesh, PartitionSpec())
  devices = list(mesh.devices.flat)

  def one(x):
    if isinstance(x, jax.Array):
      if x.sharding.is_equivalent_to(rep, x.ndim):
        return x
      if jax.process_count() == 1 and len(x.devices()) == 1:
        # An array on one device of the mesh (the env's videos, on the default device) keeps its
        # buffer as that device's copy; the other devices get a device-to-device copy.
        (home,) = x.devices()
        shards = [x if d == home else jax.device_put(x, d) for d in devices]
        return jax.make_array_from_single_device_arrays(x.shape, rep, shards)
    return put(x, rep)
  return jax.tree.map(one, tree)


def to_host(tree):
  """Global (possibly multi-host) arrays -> numpy on every process."""
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils  # stable helper; only needed across hosts
    return multihost_utils.process_allgather(tree, tiled=True)
  return jax.tree.map(np.asarray, tree)


def sync(name: str) -> None:
  """All processes wait here (multi-host); nothing with one process."""
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils
    multihost_utils.sync_global_devices(name)


def any_process(flag: bool) -> bool:
  """`flag` OR-ed over all processes (multi-host: an allgather of one bool), the same answer on
  every process. The loop's stop check goes through it: a signal that reaches some processes an
  iteration before others (or not at all) would otherwise send them down different paths, one to
  its checkpoint's collectives and one to the next iteration's, and the run hangs."""
  if jax.process_count() == 1:
    return bool(flag)
  from jax.experimental import multihost_utils
  return bool(np.any(multihost_utils.process_allgather(np.asarray(flag, bool))))


def _per_device(fn, mesh: Mesh, in_specs):
  """`fn` (already vmapped over seeds) as a shard_map over the seed axis: each device runs it on
  its own seeds. No replication check: every output is split over seeds, and the check has no
  rules for some of the body's primitives (Pallas calls, custom_vmap)."""
  return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=PartitionSpec(AXIS),
                       check_vma=False)


def jit_seeds(fn, mesh: Mesh, donate: bool = False):
  """`jax.jit(jax.vmap(fn))` with every input and output sharded over seeds, each device running
  the vmap over its own seeds (shard_map)."""
  sh = seed_sharding(mesh)

  def per_seeds(*args):
    return _per_device(jax.vmap(fn), mesh, PartitionSpec(AXIS))(*args)
  per_seeds.__name__ = per_seeds.__qualname__ = getattr(fn, "__name__", "fn")
  return jax.jit(per_seeds, in_shardings=sh, out_shardings=sh,
                 donate_argnums=(0,) if donate else ())


def jit_seeds_with_constants(fn, constants, mesh: Mesh, donate: bool = False) -> "WithConstants":
  """`jit_seeds` for `fn(constants, *args)`: `constants` (a pytree of arrays the same for every
  seed, e.g. distractor videos) replicated on every device (`replicate`: pass the same replicated
  tree to several programs to keep one copy) and passed to the executable as an input, not
  vmapped; the result is called, lowered and compiled with `*args` alone."""
  sh, rep = seed_sharding(mesh), NamedSharding(mesh, PartitionSpec())

  def per_seeds(c, args):
    def local(c, args):
      return jax.vmap(lambda *a: fn(c, *a))(*args)
    return _per_device(local, mesh, (PartitionSpec(), PartitionSpec(AXIS)))(c, args)
  per_seeds.__name__ = per_seeds.__qualname__ = getattr(fn, "__name__", "fn")
  jitted = jax.jit(per_seeds, in_shardings=(rep, sh), out_shardings=sh,
                   donate_argnums=(1,) if donate else ())
  return WithConstants(jitted, replicate(constants, mesh))


class WithConstants:
  """A jitted `f(constants, args)` with its constants bound: `self(*args)`, `self.lower(*args)`
  (whose `.compile()` is again called with `*args`), and `jax.eval_shape(self, *args)`."""

  def __init__(self, jitted, constants):
    self._jitted, self._constants = jitted, constants
    self.__name__ = jitted.__name__

  def __call__(self, *args):
    return self._jitted(self._constants, args)

  def lower(self, *args):
    return _Lowered(self._jitted.lower(self._constants, args), self._constants)


class _Lowered:
  def __init__(self, lowered, constants):
    self._lowered, self._constants = lowered, constants

  def as_text(self) -> str:
    return self._lowered.as_text()

  def compile(self) -> "_Compiled":
    return _Compiled(self._lowered.compile(), self._constants)


class _Compiled:
  """The executable, called with `*args` alone; `memory_analysis()` is XLA's (memory.py)."""

  def __init__(self, exe, constants):
    self._exe, self._constants = exe, constants

  def __call__(self, *args):
    return self._exe(self._constants, args)

  def memory_analysis(self):
    return self._exe.memory_analysis()
