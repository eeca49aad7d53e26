"""Checkpoints of the whole vmapped RunState with orbax, and the checks that make --resume exact.

Layout: `<logdir>/checkpoints/iter_<NNNNNNNN>/state` (orbax, written to a temporary directory and
renamed when complete) and `.../meta.json` (iteration, env steps, resolved config), written last
and atomically, so a checkpoint without `meta.json` (killed mid-save) is ignored. The newest
`KEEP` checkpoints are kept. Restoring checks the config first (every field but
`config.RESUMABLE_FIELDS` must match) and wraps any orbax failure in `CheckpointError`; the caller
restores before touching the run directory, so a bad checkpoint overwrites nothing. A save that
runs out of disk space removes what it wrote and raises `CheckpointWriteError`, naming the space
free, the state's size and the newest complete checkpoint (intact: --resume continues from it);
`disk_warning` says at start-up when the checkpoints may not fit (orbax compresses: the replay's
unwritten part costs ~nothing, so the uncompressed size is an upper bound).
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import re
import shutil
from typing import Any, Callable

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from mjx_infopower.train import config as config_lib
from mjx_infopower.train.memory import GiB, nbytes
from mjx_infopower.train import sharding

DIR = "checkpoints"
KEEP = 2
_NAME = re.compile(r"^iter_(\d{8})$")


class CheckpointError(RuntimeError):
  """A checkpoint that cannot be resumed from (corrupt, incomplete or made by another config)."""


class CheckpointWriteError(OSError):
  """A checkpoint that could not be written for want of disk space; the older ones are intact."""


def _no_space(e: BaseException) -> bool:
  """Whether `e` is a write that found the disk full (orbax / tensorstore raise a ValueError
  "RESOURCE_EXHAUSTED: ... No space left on device [os_error_code='28']")."""
  return ((isinstance(e, OSError) and e.errno == errno.ENOSPC)
          or "No space left on device" in str(e) or "os_error_code='28'" in str(e))


def _free_bytes(path: str) -> int:
  """Free bytes on the file system of `path` (or of its nearest existing parent)."""
  path = os.path.abspath(path)
  while not os.path.exists(path):
    path = os.path.dirname(path)
  return shutil.disk_usage(path).free


def disk_warning(logdir: str, state_bytes: int) -> str | None:
  """A warning when the file system of `logdir` has less free space than the checkpoints still to
  be written may take before pruning: `KEEP` + 1 states less the complete ones already there
  (each at most `state_bytes`, uncompressed). None when they fit."""
  have = min(len(complete(logdir)), KEEP)
  need = (KEEP + 1 - have) * state_bytes
  free = _free_bytes(logdir)
  if free >= need:
    return None
  return (f"[train] warning: {free / GiB:.3g} GiB free for {_dir(logdir)}, and its checkpoints may "
          f"take up to {need / GiB:.3g} GiB ({KEEP} kept + the one being written, "
          f"{state_bytes / GiB:.3g} GiB each before compression; the replay compresses as far as "
          "it is unwritten): a save that finds the disk full stops the run, its newest checkpoint "
          "intact")


def _dir(logdir: str) -> str:
  return os.path.join(os.path.abspath(logdir), DIR)


def save(logdir: str, state, iteration: int, env_steps: int, cfg: config_lib.TrainConfig,
         capacity: int) -> str:
  """Writes state + meta for `iteration`; blocks until complete; prunes old ones. Returns the path."""
  path = os.path.join(_dir(logdir), f"iter_{iteration:08d}")
  if os.path.exists(os.path.join(path, "meta.json")):  # complete: a re-save of the same iteration
    return path                                          # (on exit right after a periodic save)
  if os.path.exists(path):  # left by a process killed mid-save (orbax's temporary directory)
    if jax.process_index() == 0:
      shutil.rmtree(path)
    sharding.sync("mjx_infopower_checkpoint_clear")
  ckptr = ocp.StandardCheckpointer()
  try:
    ckptr.save(os.path.join(path, "state"), _without_empty(state))
    ckptr.wait_until_finished()
  except Exception as e:
    if not _no_space(e):
      raise
    if jax.process_index() == 0:
      shutil.rmtree(path, ignore_errors=True)     # the part written: it would hold the space
    try:
      last, meta = latest(logdir)
      newest = f"{last} (iteration {meta['iteration']}, {meta['env_steps']} env steps)"
    except CheckpointError:
      newest = "none, so --resume starts the run over"
    raise CheckpointWriteError(
        errno.ENOSPC,
        f"no space left on device writing checkpoint {path} ({_free_bytes(path) / GiB:.3g} GiB free "
        f"there; the state is {nbytes(state) / GiB:.3g} GiB before compression, and {KEEP} "
        f"checkpoints are kept besides the one being written). The newest complete checkpoint is "
        f"{newest}; metrics.jsonl keeps its records. Free space (or move the run directory) and "
        "run again with --resume") from e
  finally:
    ckptr.close()
  if jax.process_index() == 0:
    meta = {"iteration": iteration, "env_steps": env_steps, "capacity": capacity,
            "config": dataclasses.asdict(cfg), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    tmp = os.path.join(path, "meta.json.tmp")
    with open(tmp, "w") as f:
      json.dump(meta, f, indent=1, sort_keys=True)
    os.replace(tmp, os.path.join(path, "meta.json"))
    for old in complete(logdir)[:-KEEP]:
      os.remove(os.path.join(old, "meta.json"))   # first: a half-deleted one is not "complete"
      shutil.rmtree(old, ignore_errors=True)
  sharding.sync("mjx_infopower_checkpoint_saved")  # every process leaves with meta.json written,
  return path                                      # so a re-save's check above agrees on all


def flags_warning(meta: dict, xla_flags: str) -> str | None:
  """A warning when the checkpoint was written under other XLA_FLAGS (e.g. --fast-compile's -O0):
  the run resumes, but its floats will not match an uninterrupted run's bit for bit."""
  saved = meta.get("xla_flags")
  if saved is None or saved.split() == xla_flags.split():
    return None
  return (f"[train] warning: the checkpoint was written with XLA_FLAGS={saved!r}, this process has "
          f"{xla_flags!r}: the resumed run continues, but not bit for bit as one uninterrupted run "
          "(resume with the same --fast-compile setting for that)")


def complete(logdir: str) -> list[str]:
  """Paths of complete checkpoints (meta.json present), oldest first."""
  root = _dir(logdir)
  if not os.path.isdir(root):
    return []
  names = sorted(n for n in os.listdir(root) if _NAME.match(n))
  return [os.path.join(root, n) for n in names if os.path.exists(os.path.join(root, n, "meta.json"))]


def latest(logdir: str) -> tuple[str, dict]:
  """(path, meta) of the newest complete checkpoint; CheckpointError if there is none or it is bad."""
  return find(logdir)


def find(logdir: str, iteration: int | None = None) -> tuple[str, dict]:
  """(path, meta) of the complete checkpoint of `iteration` (None: the newest); CheckpointError
  if there is none (listing the complete ones) or its meta.json is bad."""
  paths = complete(logdir)
  if iteration is None:
    if not paths:
      raise CheckpointError(f"no complete checkpoint under {_dir(logdir)}")
    path = paths[-1]
  else:
    want = [p for p in paths if os.path.basename(p) == f"iter_{iteration:08d}"]
    if not want:
      have = [int(_NAME.match(os.path.basename(p)).group(1)) for p in paths]
      raise CheckpointError(f"no complete checkpoint of iteration {iteration} under {_dir(logdir)} "
                            f"(complete ones: {have or 'none'})")
    path = want[0]
  try:
    with open(os.path.join(path, "meta.json")) as f:
      meta = json.load(f)
    int(meta["iteration"]), int(meta["env_steps"]), dict(meta["config"])
  except (OSError, ValueError, KeyError, TypeError) as e:
    raise CheckpointError(f"checkpoint {path} has a corrupt meta.json: {e!r}") from e
  return path, meta


def check_config(meta: dict, cfg: config_lib.TrainConfig, path: str, capacity: int) -> None:
  """CheckpointError listing the fields where `cfg` differs from the checkpointed run's config.

  `replay_capacity` may differ as long as the resolved capacity (`capacity`, frames) is the same:
  with `replay_capacity=0` it follows `env_steps`, so extending a run needs the old capacity.
  """
  if int(meta.get("capacity", -1)) != capacity:
    raise CheckpointError(f"checkpoint {path} has a replay of {meta.get('capacity')} frames per seed, "
                          f"this config {capacity}; pass --replay-capacity {meta.get('capacity')} to "
                          "continue it (with replay_capacity 0 the capacity follows --env-steps)")
  saved = config_lib.TrainConfig.with_defaults(meta["config"])
  now = cfg.json_dict()                                # same JSON normalisation as the saved one
  diff = sorted(k for k in set(saved) | set(now)
                if k not in config_lib.RESUMABLE_FIELDS + ("replay_capacity",) and saved.get(k) != now.get(k))
  if diff:
    detail = ", ".join(f"{k}: checkpoint {saved.get(k)!r} vs now {now.get(k)!r}" for k in diff)
    raise CheckpointError(f"checkpoint {path} is incompatible with this config ({detail})")


def _restore_error(path: str, e: Exception) -> CheckpointError:
  """One line: the checkpoint, orbax's first line (tensorstore appends pages of its spec) and the
  older complete checkpoint, if there is one."""
  detail = (str(e).strip().splitlines() or [""])[0]
  detail = detail.split(" See full TensorStore details")[0][:300]
  others = [p for p in complete(os.path.dirname(os.path.dirname(path))) if p != path]
  hint = (f"; the older complete checkpoint {others[-1]} is untouched (move {path} aside to use "
          "it)" if others else "")
  return CheckpointError(f"checkpoint {path} is corrupt or incompatible with this program "
                         f"(restore failed: {type(e).__name__}: {detail}){hint}")


def _empty(x) -> bool:
  return math.prod(x.shape) == 0


def _without_empty(tree):
  """`tree` with its zero-size arrays as None: orbax cannot save them ("Cannot save arrays with
  zero size"), and they hold nothing (an env state's `mjx.Data` has some, e.g. `act` without
  actuator state)."""
  return jax.tree.map(lambda x: None if _empty(x) else x, tree)


def _with_empty(restored, abstract):
  """`restored` (from a `_without_empty` tree) with its zero-size arrays back, as in `abstract`."""
  # None counts as a leaf on both sides: a None field of the state (RunState.stream of a run of
  # whole episodes) must line up with the restored None, not shift every leaf after it
  want, treedef = jax.tree.flatten(abstract, is_leaf=lambda x: x is None)
  got = jax.tree.leaves(restored, is_leaf=lambda x: x is None)
  if len(got) != len(want):
    return restored                       # the structure check after it names the mismatch

  def fill(g, w):
    if g is not None or w is None or not _empty(w):
      return g
    zero = jnp.zeros(w.shape, w.dtype)
    sharding = getattr(w, "sharding", None)
    return jax.device_put(zero, sharding) if sharding is not None else zero
  return treedef.unflatten([fill(g, w) for g, w in zip(got, want)])


def restore(path: str, abstract_state):
  """The state saved at `path`, laid out like `abstract_state` (ShapeDtypeStructs with shardings)."""
  ckptr = ocp.StandardCheckpointer()
  try:
    state = ckptr.restore(os.path.join(path, "state"), _without_empty(abstract_state))
  except Exception as e:  # orbax/tensorstore raise many types for truncated or foreign files
    raise _restore_error(path, e) from e
  finally:
    ckptr.close()
  state = _with_empty(state, abstract_state)
  got = jax.tree.structure(state)
  want = jax.tree.structure(abstract_state)
  if got != want:
    raise CheckpointError(f"checkpoint {path} holds a different state structure than this program")
  return state


def restore_fields(path: str, abstract_fields: dict, abstract_state: Callable[[], Any]) -> dict:
  """Only some top-level fields of the saved state, {field: value}, laid out like
  `abstract_fields` ({field: tree of ShapeDtypeStructs with shardings}); the rest (the replay) is
  not read, with orbax's partial restore. An orbax without partial restore restores the whole
  state, laid out like `abstract_state()` (called only then), and keeps the fields.
  CheckpointError as `restore`."""
  item = dict(abstract_fields)
  try:
    args = ocp.args.PyTreeRestore(item=item, restore_args=ocp.checkpoint_utils.construct_restore_args(item),
                                  partial_restore=True)
  except TypeError:   # orbax before partial_restore
    state = restore(path, abstract_state())
    return {f: getattr(state, f) for f in item}
  try:
    state = ocp.PyTreeCheckpointer().restore(os.path.join(path, "state"), args=args)
  except Exception as e:  # as in restore: many error types for truncated or foreign files
    raise _restore_error(path, e) from e
  if jax.tree.structure(state) != jax.tree.structure(item):
    raise CheckpointError(f"checkpoint {path} holds a different state structure than this program")
  return state
