"""Pre-run device-memory estimate: refuse a seeds x capacity that cannot fit, before allocating.

Per seed: the exact bytes of `RunState` (from `jax.eval_shape` of the init program, so the replay,
params, optimiser states; nothing is allocated) plus an activation estimate for one iteration:
- updates: `ACTIVATION_FACTOR` x the float32 image batch B*T*H*W*3*4 bytes (conv activations
  kept for the backward pass, the RSSM and imagination are small beside them), and
- collection / evaluation: the trajectories K*(L+1) and eval_episodes*(L+1) frames with their
  float copies in the encoder.
The iteration donates its state, so the state is counted once. The programs' replicated inputs (the
distractor videos of both splits, `program.make_train_with_constants`) are counted once per device,
not per seed. `HEADROOM` of the device is kept
free for XLA's own buffers and fragmentation. The estimate is deliberately simple; it exists to
turn an out-of-memory crash an hour into a run into a clear message before it starts.
"""

from __future__ import annotations

import dataclasses
import math
import os

import jax
import numpy as np

ACTIVATION_FACTOR = 8      # float activations kept per input pixel value during an update (heuristic)
HEADROOM = 0.9             # fraction of the device limit the estimate may use
GiB = 1024 ** 3


@dataclasses.dataclass(frozen=True)
class Estimate:
  state_bytes: int          # one seed's RunState (exact, eval_shape)
  replay_bytes: int         # of which the replay
  activation_bytes: int     # one seed's iteration temporaries (heuristic)
  frame_bytes: int          # replay bytes per frame (for the capacity that fits)
  seeds_per_device: int
  shared_bytes: int = 0     # replicated inputs on every device (the distractor videos; exact)

  @property
  def per_seed(self) -> int:
    return self.state_bytes + self.activation_bytes

  @property
  def per_device(self) -> int:
    return self.seeds_per_device * self.per_seed + self.shared_bytes


def device_limit_bytes(cfg, device=None) -> tuple[int, str]:
  """(bytes, where from): --memory-limit-gb, else memory_stats()['bytes_limit'], else host RAM."""
  if cfg.memory_limit_gb > 0:
    return int(cfg.memory_limit_gb * GiB), "--memory-limit-gb"
  device = device or jax.local_devices()[0]
  stats = None
  try:
    stats = device.memory_stats()
  except Exception:  # some backends do not implement it
    stats = None
  if stats and stats.get("bytes_limit"):
    return int(stats["bytes_limit"]), f"{device.platform} memory_stats()['bytes_limit']"
  return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "host RAM (no device memory_stats)"


def _nbytes(tree) -> int:
  # each array once (the train and eval envs may share one)
  leaves = {id(x): x for x in jax.tree.leaves(tree)}.values()
  return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in leaves)


def estimate(cfg, shapes, episode_len: int, num_devices: int, shared=None) -> Estimate:
  """Bytes per seed of one seed's `RunState` `shapes` (ShapeDtypeStructs, e.g. from
  `jax.eval_shape(init_fn, key, hparams)`: nothing allocated) and of one iteration's activations;
  `shared`, the programs' replicated inputs (arrays or shapes), counted once per device."""
  state_bytes = _nbytes(shapes)
  replay_bytes = _nbytes(shapes.replay)
  frame_bytes = replay_bytes // shapes.replay.obs.shape[0]
  pixels = cfg.image_size * cfg.image_size * 3
  update_act = ACTIVATION_FACTOR * cfg.batch_size * cfg.seq_len * pixels * 4
  rollout_frames = (cfg.envs_per_seed + cfg.eval_episodes) * (episode_len + 1)
  rollout_act = rollout_frames * pixels * (1 + 4)
  return Estimate(state_bytes=state_bytes, replay_bytes=replay_bytes,
                  activation_bytes=update_act + rollout_act, frame_bytes=frame_bytes,
                  seeds_per_device=math.ceil(cfg.seeds / num_devices),
                  shared_bytes=_nbytes(shared) if shared is not None else 0)


def _seeds(n: int) -> str:
  return f"{n} seed" + ("" if n == 1 else "s")


def check(cfg, est: Estimate, limit_bytes: int, source: str, num_devices: int) -> None:
  """Raises MemoryError naming the largest seed count and replay capacity that would fit."""
  budget = HEADROOM * limit_bytes
  if est.per_device <= budget:
    return
  seed_budget = max(budget - est.shared_bytes, 0)     # what the replicated videos leave for seeds
  max_seeds = int(seed_budget // est.per_seed) * num_devices
  per_seed_budget = seed_budget / est.seeds_per_device
  non_replay = est.per_seed - est.replay_bytes
  max_capacity = int((per_seed_budget - non_replay) // est.frame_bytes) if per_seed_budget > non_replay else 0
  raise MemoryError(
      f"estimated device memory {est.per_device / GiB:.2f} GiB per device "
      f"({_seeds(est.seeds_per_device)} x ({est.state_bytes / GiB:.3f} GiB state, of which "
      f"{est.replay_bytes / GiB:.3f} GiB replay, + {est.activation_bytes / GiB:.3f} GiB activations)"
      f" + {est.shared_bytes / GiB:.3f} GiB distractor videos) "
      f"exceeds {HEADROOM:.0%} of the {limit_bytes / GiB:.2f} GiB limit ({source}) on {num_devices} device(s). "
      f"Largest seed count that fits: --seeds {max_seeds}; largest replay capacity that fits "
      f"{_seeds(cfg.seeds)}: --replay-capacity {max_capacity} frames"
      + ("" if max_capacity > 0 else " (none: shrink the batch, the networks or the video set)")
      + (f". The distractor videos alone ({est.shared_bytes / GiB:.3f} GiB, on every device) use the "
         f"budget up: fewer or shorter videos in --video-dir" if est.shared_bytes >= budget else ""))
