"""Device-memory checks: refuse a seeds x capacity that cannot fit, before it runs out of memory.

Two checks, both raising MemoryError with the largest seed count and replay capacity that fit:
1. `estimate` + `check`, before anything is allocated. Per seed: the exact bytes of `RunState`
   (from `jax.eval_shape` of the init program: the replay, params, optimiser states) plus an
   activation estimate for one iteration:
   - updates: B*T frames x the encoder's conv activations (`conv_floats`: outputs and, under
     `conv_impl="patches"`, the patch matrices) x `UPDATE_COPIES` float32 copies kept for the
     backward pass, x `DECODER_FACTOR` with a reconstruction decoder (the `ba` bound). Calibrated on
     XLA's own `memory_analysis()` of the update program on CPU at the paper's sizes (64x64, A=6):
     infopower-nwj 250 / 758 MB of temporaries at B x T = 8x16 / 16x25 (this formula: 246 / 769),
     dreamer 1076 MB at 16x25 (1115); the RSSM and imagination are small beside the convs
     (horizon 1 against 15: 774 against 758 MB). This check counts `EARLY_SHARE` of that: a GPU's
     buffer assignment is not CPU's and was not measured, and refusing a run that fits is worse
     than letting check 2 (exact) refuse it once compiled;
   - collection / evaluation: the trajectories K*(L+1) and eval_episodes*(L+1) frames with their
     float copies in the encoder.
2. `check_compiled`, once each program has compiled and before it first runs: XLA's own
   `memory_analysis()` of the executable (per device) in place of the activation estimate. The
   estimate is a heuristic; this one is what XLA will allocate (on GPU and CPU alike), so a
   config the estimate let through still stops with a clear message before its first iteration,
   not out of memory later.
The iteration donates its state, so the state is counted once. The programs' replicated inputs (the
distractor videos of both splits, `program.make_train_with_constants`) are counted once per device,
not per seed. `HEADROOM` of the device is kept free for XLA's own buffers and fragmentation.
On CPU the limit is the host's RAM (its cgroup limit, if lower), shared by the host devices the
run's mesh uses.
"""

from __future__ import annotations

import dataclasses
import math
import os

import jax
import numpy as np

UPDATE_COPIES = 2.0        # float32 copies of the encoder's conv activations per frame in an update
DECODER_FACTOR = 1.45      # a reconstruction decoder's (Dreamer's) share on top (calibrated, above)
EARLY_SHARE = 0.5          # of those activations counted before compiling (check 2 has XLA's figure)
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
  min_capacity: int = 1     # the smallest replay the program accepts (one iteration's frames, seq_len)
  activation_source: str = "estimated"

  @property
  def per_seed(self) -> int:
    return self.state_bytes + self.activation_bytes

  @property
  def per_device(self) -> int:
    return self.seeds_per_device * self.per_seed + self.shared_bytes


CGROUP_LIMIT_FILES = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")


def _host_ram_bytes() -> int:
  """Physical RAM, or the cgroup's memory limit (containers, CI) when that is lower."""
  ram = int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
  for path in CGROUP_LIMIT_FILES:
    try:
      with open(path) as f:
        text = f.read().strip()
    except OSError:
      continue
    if text.isdigit():
      ram = min(ram, int(text))
  return ram


def device_limit_bytes(cfg, device=None, num_devices: int = 1) -> tuple[int, str]:
  """(bytes per device, where from): --memory-limit-gb, else memory_stats()['bytes_limit'], else
  on CPU the host's RAM divided among the `num_devices` (host) devices the run's mesh uses;
  (0, why) where no limit is known (no check)."""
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
  if device.platform == "cpu":
    n = max(1, min(num_devices, len(jax.local_devices())))
    return _host_ram_bytes() // n, "host RAM" + (f" / {n} host devices" if n > 1 else "")
  return 0, (f"{device.platform} reports no memory limit: pass --memory-limit-gb to check the "
             "config against one")


def nbytes(tree) -> int:
  """Bytes of a tree's arrays (or ShapeDtypeStructs), uncompressed, each array once (the train
  and eval envs may share one)."""
  leaves = {id(x): x for x in jax.tree.leaves(tree) if hasattr(x, "dtype")}.values()
  return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in leaves)


def conv_floats(image_size: int, channels, kernel: int = 4, stride: int = 2, patches: bool = True) -> int:
  """Floats per frame of a conv stack's outputs (and its patch matrices, `patches`)."""
  s, c_in, total = image_size, 3, 0
  for c in channels:
    s = (s - kernel) // stride + 1
    total += s * s * (c + (kernel * kernel * c_in if patches else 0))
    c_in = c
  return total


def update_activation_bytes(cfg) -> int:
  """One seed's update temporaries (the calibrated estimate of the module docstring)."""
  from mjx_infopower.agents import config as agents_config
  acfg = agents_config.load(cfg.variant, cfg.agent_overrides())
  def convs(part):   # float32 bytes per frame of the stack in the form "auto" picks for `part`
    patches = agents_config.resolve_conv_impl(acfg.conv_impl, part) in ("patches", "s2d")
    return UPDATE_COPIES * 4 * conv_floats(cfg.image_size, acfg.encoder_channels, patches=patches)
  per_frame = convs("encoder")
  if acfg.obs_bound == "ba":   # the decoder's share, in its own form (the same as the encoder's
    per_frame += (DECODER_FACTOR - 1.0) * convs("decoder")   # on the CPU: x DECODER_FACTOR)
  return int(cfg.batch_size * cfg.seq_len * per_frame)


def estimate(cfg, shapes, episode_len: int, num_devices: int, shared=None) -> Estimate:
  """Bytes per seed of one seed's `RunState` `shapes` (ShapeDtypeStructs, e.g. from
  `jax.eval_shape(init_fn, key, hparams)`: nothing allocated) and of one iteration's activations;
  `shared`, the programs' replicated inputs (arrays or shapes), counted once per device."""
  state_bytes = nbytes(shapes)
  replay_bytes = nbytes(shapes.replay)
  frame_bytes = replay_bytes // shapes.replay.obs.shape[0]
  pixels = cfg.image_size * cfg.image_size * 3
  rollout_frames = cfg.frames_per_iteration(episode_len) + cfg.eval_episodes * (episode_len + 1)
  rollout_act = rollout_frames * pixels * (1 + 4)
  return Estimate(state_bytes=state_bytes, replay_bytes=replay_bytes,
                  activation_bytes=int(EARLY_SHARE * update_activation_bytes(cfg)) + rollout_act,
                  frame_bytes=frame_bytes,
                  seeds_per_device=math.ceil(cfg.seeds / num_devices),
                  shared_bytes=nbytes(shared) if shared is not None else 0,
                  min_capacity=(cfg.envs_per_seed * max(cfg.prefill_ticks(episode_len), cfg.collect_steps, cfg.seq_len)
                                if cfg.streaming else max(cfg.envs_per_seed * (episode_len + 1), cfg.seq_len)))


def _seeds(n: int) -> str:
  return f"{n} seed" + ("" if n == 1 else "s")


def check(cfg, est: Estimate, limit_bytes: int, source: str, num_devices: int,
          total_devices: int | None = None) -> None:
  """Raises MemoryError naming the largest seed count and replay capacity that would fit.

  num_devices: the devices the seeds are spread over (the mesh); total_devices: all devices the
  mesh could use (a seed count that is a multiple of it spreads over all of them)."""
  if limit_bytes <= 0:        # no limit known (device_limit_bytes said why)
    return
  budget = HEADROOM * limit_bytes
  if est.per_device <= budget:
    return
  total_devices = total_devices or num_devices
  seed_budget = max(budget - est.shared_bytes, 0)     # what the replicated videos leave for seeds
  max_seeds = int(seed_budget // est.per_seed) * total_devices
  per_seed_budget = seed_budget / est.seeds_per_device
  capacity = est.replay_bytes // est.frame_bytes
  fixed = est.per_seed - capacity * est.frame_bytes   # all but the frames (the replay's counter too)
  max_capacity = int((per_seed_budget - fixed) // est.frame_bytes) if per_seed_budget > fixed else 0
  if cfg.streaming:   # one ring per env: the capacity must divide into envs_per_seed rings
    max_capacity -= max_capacity % cfg.envs_per_seed
  seeds_text = f"--seeds {max_seeds}" if max_seeds > 0 else "none"
  cap_text = (f"--replay-capacity {max_capacity} frames" if max_capacity >= est.min_capacity else
              f"none (the smallest replay this config accepts is {est.min_capacity} frames: shrink the "
              "batch, the networks or the video set)")
  raise MemoryError(
      f"{est.activation_source} device memory {est.per_device / GiB:.3g} GiB per device "
      f"({_seeds(est.seeds_per_device)} x ({est.state_bytes / GiB:.3f} GiB state, of which "
      f"{est.replay_bytes / GiB:.3f} GiB replay, + {est.activation_bytes / GiB:.3f} GiB activations)"
      f" + {est.shared_bytes / GiB:.3f} GiB distractor videos) "
      f"exceeds {HEADROOM:.0%} of the {limit_bytes / GiB:.3g} GiB limit ({source}) on {num_devices} device(s). "
      f"Largest seed count that fits: {seeds_text}"
      + (f" (a multiple of {total_devices} spreads over all {total_devices} devices)"
         if max_seeds > 0 and total_devices > 1 else "")
      + f"; largest replay capacity that fits {_seeds(cfg.seeds)}: {cap_text}"
      + (f". The distractor videos alone ({est.shared_bytes / GiB:.3f} GiB, on every device) use the "
         f"budget up: fewer or shorter videos in --video-dir" if est.shared_bytes >= budget else "")
      + _limit_hint(source))


def _limit_hint(source: str) -> str:
  """How to raise a GPU's limit, which is the share of the card JAX preallocates (an 8-seed 1M
  walker run on an H100 needs ~58 GiB by XLA's count, and 0.75 of the card is 59.4)."""
  if not source.startswith("gpu memory_stats") or \
      os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", "").lower() == "false":
    return ""
  frac = os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION")
  return (". That limit is the share of the card JAX preallocates, XLA_PYTHON_CLIENT_MEM_FRACTION="
          f"{frac if frac else '0.75 (the default)'}: a larger one (e.g. 0.9, with nothing else on "
          "the card) raises it")


def compiled_temp_bytes(executable) -> int | None:
  """What a compiled program allocates per device beyond its (donated) inputs: temporaries plus
  outputs that do not reuse an input's buffer; None where XLA gives no memory analysis."""
  try:
    ma = executable.memory_analysis()
  except Exception:  # not implemented on this backend
    return None
  if ma is None:
    return None
  return int(ma.temp_size_in_bytes + max(ma.output_size_in_bytes - ma.alias_size_in_bytes, 0))


def check_compiled(cfg, est: Estimate, executable, name: str, limit_bytes: int, source: str,
                   num_devices: int, total_devices: int | None = None) -> int | None:
  """`check` with the activations replaced by what the compiled program `executable` allocates;
  returns those bytes per device (None where XLA gives no analysis)."""
  temp = compiled_temp_bytes(executable)
  if temp is None:
    return None
  exact = dataclasses.replace(
      est, activation_bytes=math.ceil(temp / est.seeds_per_device),
      activation_source=f"XLA's memory analysis of the compiled {name} program:")
  check(cfg, exact, limit_bytes, source, num_devices, total_devices)
  return exact.per_device
