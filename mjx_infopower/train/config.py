"""Training configuration: one typed dataclass, named presets, and resolution of derived sizes.

The CLI (`train/cli.py`) is generated from `TrainConfig`'s fields and their `help` metadata, so
defaults live here only. Defaults reproduce the paper's protocol (Algorithm 1 and appendix,
"Implementation details"): 7 random prefill episodes, then 100 updates on batches of 50 sequences
of length 50, then one 1000-env-step episode (action repeat 2) with the current policy.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from mjx_infopower.agents import config as agents_config

# Hyperparameters that may take one value per seed (vmapped alongside seeds): a dotted name goes
# to the agent's TrainState (see program.apply_hparams); "level" goes to the env's distractor state.
PER_SEED_KEYS = ("empowerment_weight", "c0", "level")
# The env's distractor settings (envs.pixel_env.DISTRACTORS) as the CLI spells them: "none" for None
# (a test checks the two lists agree; the env module is not imported here, it pulls in MJX).
DISTRACTORS = ("natural", "procedural", "agent", "shifted-agent", "none")


# The AgentConfig fields whose variants' defaults changed at each revision of them, with the
# values they had before; a run's `agent_defaults` revision pins every change made after it
# (TrainConfig.agent_overrides), so the newest revision pins nothing.
_DEFAULTS_CHANGED: dict[int, dict[str, Any]] = {
    2: {"empowerment_center": False},   # thirty-fifth session: centred (README "Decisions")
    # fiftieth session: the value net's forward once (agents.behavior.actor_and_critic_view; the
    # same values, gradients to float summation order, so a run resumes bit for bit only as it ran)
    3: {"value_once": False},
    # fifty-first session: the imagined reward and bonus on states 1..H-1 alone (the same loss to
    # float summation order; behavior/reward and behavior/empowerment average over H-1 states)
    4: {"trim_last_reward": False},
}
AGENT_DEFAULTS: dict[int, dict[str, Any]] = {
    rev: {k: v for later, old in _DEFAULTS_CHANGED.items() if later > rev for k, v in old.items()}
    for rev in range(1, max(_DEFAULTS_CHANGED) + 1)}
# "4 = now; 3 = before trim_last_reward became the default; ..." for --agent-defaults' help
_REVISIONS_HELP = "; ".join(
    [f"{max(AGENT_DEFAULTS)} = now"]
    + [f"{rev - 1} = before {', '.join(_DEFAULTS_CHANGED[rev])} became the default"
       for rev in sorted(_DEFAULTS_CHANGED, reverse=True)])


def _f(default, help_text, **kw):
  """A dataclass field carrying its CLI help text (the CLI is generated from these)."""
  if isinstance(default, (dict, list)):
    return dataclasses.field(default_factory=lambda: type(default)(default), metadata={"help": help_text, **kw})
  return dataclasses.field(default=default, metadata={"help": help_text, **kw})


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """Everything that defines a training run (shape-fixing fields are static; see STYLE.md)."""

  # What to train.
  task: str = _f("walker-walk", "DMC task, e.g. walker-walk, cheetah-run, cartpole-balance_sparse")
  variant: str = _f("infopower-nwj", "agent variant (agents.VARIANTS), e.g. infopower-nwj, dreamer")
  distractor: str = _f("natural", "background distractor: natural | procedural | agent | shifted-agent | none")
  level: int = _f(3, "distractor level 1, 2, 3 (window 32, 40, 64 px); per-seed values via --per-seed level=...")
  grayscale: bool = _f(False, "grayscale distractor videos (paper Table 2)")
  video_dir: str = _f("", "directory of distractor videos ('' = the distractors package default)")
  agent_fraction: float = _f(1 / 3, "share of agent-behind-agent videos among 'natural' distractors "
                             "(paper appendix: 1 in 3; 0 = the videos alone, Table 2's Kinetics setting)")
  image_size: int = _f(64, "observation height = width in pixels")
  action_repeat: int = _f(2, "physics-control steps per agent step")
  agent: dict = _f({}, "agent overrides KEY=VALUE (value parsed as JSON when it parses), repeatable")
  agent_defaults: int = _f(max(AGENT_DEFAULTS), "revision of the agent variants' defaults the agent "
                           f"is resolved with: {_REVISIONS_HELP} (a revision runs without every change "
                           "made after it; a config.json without this field is 1, so "
                           "older runs resume as they ran)")

  # Seeds and per-seed hyperparameters.
  seeds: int = _f(1, "number of seeds, vmapped in one program (and sharded over devices)")
  seed: int = _f(0, "base seed; seed i of the run uses seed + i")
  per_seed: dict = _f({}, "per-seed traced values KEY=v1,v2,... for KEY in empowerment_weight, c0, level")

  # Algorithm 1 (paper's defaults).
  env_steps: int = _f(1_000_000, "total env (physics-control) steps per seed, prefill included")
  prefill_episodes: int = _f(7, "random-action episodes collected before training (paper: 7)")
  updates_per_iter: int = _f(100, "gradient updates per iteration (paper: 100)")
  batch_size: int = _f(50, "sequences per update batch (paper: 50)")
  seq_len: int = _f(50, "sequence length of a batch (paper: 50)")
  envs_per_seed: int = _f(1, "K envs collected in parallel per seed per iteration (paper: 1)")
  collect_steps: int = _f(0, "env ticks per env per iteration (0 = K whole episodes per iteration, "
                          "the paper's protocol at K=1); N > 0: the K envs run on across iterations, "
                          "N ticks each (a tick = one agent step, or the reset frame that starts an "
                          "episode), Dreamer's train_every with parallel envs: e.g. --envs-per-seed 16 "
                          "--collect-steps 31 keeps the paper's 100 updates per ~1,000 env steps")
  episode_steps: int = _f(0, "agent steps per collected and per evaluation episode (0 = env.episode_length, "
                          "500 at repeat 2; a shorter one makes eval/return a partial-episode return)")
  replay_capacity: int = _f(0, "replay frames per seed (0 = every frame of the run, the paper's setting)")

  # Evaluation.
  eval_every: int = _f(10_000, "evaluate every N env steps (deterministic policy, test-split videos)")
  eval_episodes: int = _f(1, "evaluation episodes per seed (run in parallel), mean return reported")
  sim_points: int = _f(64, "n: latents / simulator states subsampled from an eval episode for `sim`")
  sim_c: float = _f(0.0, "ridge width c of the similarity edge kernel, in shortest-edge units (0 = the larger rescaled graph diameter; see evaluate.py)")
  sim_state: str = _f("qpos", "ground-truth vertices of the similarity metric: qpos | qpos+qvel | qpos-local (qpos less the root's horizontal position where the camera tracks the agent)")
  video: bool = _f(True, "write an mp4 of the agent's view of an eval episode (seed 0)")
  eval_in_stream: bool = _f(False, "with collect_steps: the evaluation episodes run as extra envs "
                            "in the collection's own vmapped env step (test-split videos, the "
                            "parameters of the iteration the evaluation was due at), instead of "
                            "as a program of their own; the results are logged when the episodes "
                            "end, at the env steps they were due at (train/stream_eval.py)")

  # Host side.
  checkpoint_every: int = _f(10, "checkpoint every N iterations (and on exit)")
  memory_limit_gb: float = _f(0.0, "device memory per device in GiB for the pre-run estimate (0 = from memory_stats)")
  distributed: bool = _f(False, "call jax.distributed.initialize (multi-host; seeds shard over all hosts' devices)")
  coordinator_address: str = _f("", "jax.distributed coordinator host:port ('' = auto-detect, e.g. SLURM)")
  num_processes: int = _f(0, "jax.distributed process count (0 = auto-detect)")
  process_id: int = _f(-1, "jax.distributed process id (-1 = auto-detect)")

  # ---------------------------------------------------------------- derived quantities
  def check(self) -> "TrainConfig":
    """Raises ValueError naming the first bad field; returns self."""
    positive = ("image_size", "action_repeat", "seeds", "env_steps", "updates_per_iter", "batch_size",
                "seq_len", "envs_per_seed", "eval_every", "eval_episodes", "sim_points", "checkpoint_every")
    for name in positive:
      if getattr(self, name) <= 0:
        raise ValueError(f"config.{name} must be > 0, got {getattr(self, name)}")
    for name in ("prefill_episodes", "episode_steps", "replay_capacity", "collect_steps"):
      if getattr(self, name) < 0:
        raise ValueError(f"config.{name} must be >= 0, got {getattr(self, name)}")
    if self.prefill_episodes == 0:
      raise ValueError("config.prefill_episodes must be >= 1: updates sample from the replay")
    if self.collect_steps and self.replay_capacity % self.envs_per_seed:
      raise ValueError(f"config.replay_capacity {self.replay_capacity} must be a multiple of "
                       f"envs_per_seed {self.envs_per_seed} with collect_steps (one ring per env)")
    if self.eval_in_stream and not self.streaming:
      raise ValueError("config.eval_in_stream needs collect_steps > 0 (the envs that run on "
                       "across iterations, which the evaluation episodes join)")
    if self.video_dir and self.distractor != "natural":
      raise ValueError(f"config.video_dir ({self.video_dir!r}) is only used with distractor "
                       f"'natural', not {self.distractor!r}")
    if not 0.0 <= self.agent_fraction <= 1.0:
      raise ValueError(f"config.agent_fraction must be in [0, 1], got {self.agent_fraction}")
    if self.sim_state not in ("qpos", "qpos+qvel", "qpos-local"):
      raise ValueError(f"config.sim_state must be 'qpos', 'qpos+qvel' or 'qpos-local', got "
                       f"{self.sim_state!r}")
    if self.agent_defaults not in AGENT_DEFAULTS:
      raise ValueError(f"config.agent_defaults must be one of {sorted(AGENT_DEFAULTS)}, "
                       f"got {self.agent_defaults}")
    try:   # the agent's config is built here so that a bad variant or --agent item fails first
      agents_config.load(self.variant, self.agent_overrides())
    except KeyError as e:
      raise ValueError(f"config.variant: {e.args[0]}") from None
    except (TypeError, ValueError) as e:
      raise ValueError(f"config.agent (--agent): {e}") from None
    if self.distractor not in DISTRACTORS:
      raise ValueError(f"config.distractor must be one of {', '.join(DISTRACTORS)}, "
                       f"got {self.distractor!r}")
    if self.level not in (1, 2, 3):
      raise ValueError(f"config.level must be 1, 2 or 3, got {self.level}")
    for key, values in self.per_seed.items():
      if key not in PER_SEED_KEYS:
        raise ValueError(f"config.per_seed key {key!r} is not one of {PER_SEED_KEYS}")
      if len(values) != self.seeds:
        raise ValueError(f"config.per_seed[{key!r}] has {len(values)} values for {self.seeds} seeds")
      if key == "level" and any(v not in (1, 2, 3) for v in values):
        raise ValueError(f"config.per_seed['level'] values must be 1, 2 or 3, got {values}")
    return self

  def episode_len(self, env_episode_length: int) -> int:
    """Agent steps per collected episode."""
    return self.episode_steps or env_episode_length

  @property
  def streaming(self) -> bool:
    """Envs run on across iterations (`collect_steps` > 0) instead of K whole episodes each."""
    return self.collect_steps > 0

  def frames_per_iteration(self, env_episode_length: int) -> int:
    """Replay frames written per seed per iteration (K episodes of L steps plus their first frames;
    streaming: K x collect_steps)."""
    if self.streaming:
      return self.envs_per_seed * self.collect_steps
    return self.envs_per_seed * (self.episode_len(env_episode_length) + 1)

  def env_steps_per_iteration(self, env_episode_length: int) -> int:
    """Env steps per seed per iteration (streaming: the mean, as 1 tick in L + 1 is a reset)."""
    L = self.episode_len(env_episode_length)
    if self.streaming:
      return round(self.envs_per_seed * self.collect_steps * self.action_repeat * L / (L + 1))
    return self.envs_per_seed * L * self.action_repeat

  def prefill_rounds(self) -> int:
    """Rounds of K parallel random episodes that make up at least `prefill_episodes` episodes."""
    return math.ceil(self.prefill_episodes / self.envs_per_seed)

  def prefill_ticks(self, env_episode_length: int) -> int:
    """Streaming: ticks per env of the random prefill (its first frame included), so that the K
    envs write at least `prefill_episodes` episodes' frames between them."""
    L = self.episode_len(env_episode_length)
    return math.ceil(self.prefill_episodes * (L + 1) / self.envs_per_seed)

  def stream_env_steps(self, ticks: int, env_episode_length: int) -> int:
    """Streaming: env steps per seed after `ticks` ticks per env from the first frame (one tick
    in L + 1 is an episode's first frame, which takes no step; no episode ends early)."""
    L = self.episode_len(env_episode_length)
    return self.envs_per_seed * self.action_repeat * (ticks - math.ceil(ticks / (L + 1)))

  def prefill_env_steps(self, env_episode_length: int) -> int:
    if self.streaming:
      return self.stream_env_steps(self.prefill_ticks(env_episode_length), env_episode_length)
    return self.prefill_rounds() * self.env_steps_per_iteration(env_episode_length)

  def num_iterations(self, env_episode_length: int) -> int:
    """Training iterations (updates + one collection round) after the prefill; at least 1."""
    left = self.env_steps - self.prefill_env_steps(env_episode_length)
    n = max(1, math.ceil(left / self.env_steps_per_iteration(env_episode_length)))
    if self.streaming:   # exactly: the fewest iterations whose steps reach env_steps
      p, c = self.prefill_ticks(env_episode_length), self.collect_steps
      steps = lambda k: self.stream_env_steps(p + k * c, env_episode_length)
      while n > 1 and steps(n - 1) >= self.env_steps:
        n -= 1
      while steps(n) < self.env_steps:
        n += 1
    return n

  def capacity(self, env_episode_length: int) -> int:
    """Replay capacity in frames per seed: `replay_capacity`, or every frame the run will write."""
    if self.replay_capacity:
      return self.replay_capacity
    if self.streaming:
      ticks = self.prefill_ticks(env_episode_length) + self.num_iterations(env_episode_length) * self.collect_steps
      return self.envs_per_seed * ticks
    rounds = self.prefill_rounds() + self.num_iterations(env_episode_length)
    return rounds * self.frames_per_iteration(env_episode_length)

  def eval_period(self, env_episode_length: int) -> int:
    """Iterations between evaluations (eval_every env steps, rounded to whole iterations, >= 1)."""
    return max(1, round(self.eval_every / self.env_steps_per_iteration(env_episode_length)))

  def eval_groups(self, env_episode_length: int) -> int:
    """eval_in_stream: evaluations that can run at once, each a group of `eval_episodes` envs: an
    evaluation takes ceil(L / collect_steps) iterations and one starts every `eval_period`."""
    L = self.episode_len(env_episode_length)
    return math.ceil(math.ceil(L / self.collect_steps) / self.eval_period(env_episode_length))

  def agent_overrides(self) -> dict[str, Any]:
    """The AgentConfig overrides of this run: `agent` over its defaults revision's pins."""
    return {**AGENT_DEFAULTS[self.agent_defaults], **self.agent}

  def to_json(self) -> str:
    return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

  def json_dict(self) -> dict[str, Any]:
    """The config as config.json holds it (JSON's normalisation: tuples become lists)."""
    return json.loads(self.to_json())

  @staticmethod
  def with_defaults(saved: dict[str, Any]) -> dict[str, Any]:
    """A saved config.json dict with the fields added since it was written at their defaults
    (as JSON normalises them), so an older run compares equal to the config it was made with; one
    older than `agent_defaults` gets revision 1, the agent defaults it ran with."""
    return {**TrainConfig().json_dict(), "agent_defaults": 1, **saved}

  @classmethod
  def from_saved(cls, saved: dict[str, Any]) -> "TrainConfig":
    """The config of a saved config.json or checkpoint (`with_defaults` applied)."""
    return cls.from_dict(cls.with_defaults(saved))

  @classmethod
  def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
      raise ValueError(f"unknown config fields {unknown}")
    return cls(**d)


# Fields that may differ between a checkpointed run and its --resume (they don't change shapes or
# the computation already done). Everything else must match exactly.
RESUMABLE_FIELDS = ("env_steps", "checkpoint_every", "video", "memory_limit_gb", "distributed",
                    "coordinator_address", "num_processes", "process_id")

# Tiny agent networks for the debug preset (fields of agents.AgentConfig).
_TINY_AGENT: dict = dict(agents_config.DEBUG_OVERRIDES)

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's settings (also the dataclass defaults), spelled out.
    "paper": dict(env_steps=1_000_000, prefill_episodes=7, updates_per_iter=100, batch_size=50,
                  seq_len=50, envs_per_seed=1, action_repeat=2, image_size=64, eval_every=10_000),
    # Tiny: >= 3 iterations, nearly all compiling; the CLI compiles it at -O0 (train/cli.py
    # --fast-compile): 54 s on a 2-core AMD EPYC (eleventh session), ~2.2 min on the slower 2-core
    # Xeon of the tenth (docs/PERF_NOTES.md).
    "debug": dict(task="cartpole-balance", distractor="none", image_size=64, env_steps=200,
                  episode_steps=20, prefill_episodes=2, updates_per_iter=2, batch_size=2, seq_len=8,
                  eval_every=40, sim_points=8, checkpoint_every=1, agent=_TINY_AGENT),
    # The schedule of BENCHMARKS.md's GPU runs since the forty-fifth session: 16 envs per seed run
    # on across iterations, 31 ticks each, then the paper's 100 updates (its ratio of updates to
    # env steps and its policy refresh every ~990 env steps), evaluations in the stream, bf16
    # compute with scan unroll 15 and hoisted scan gradients. 1M env steps of one seed in 25.6 min
    # on an H100 with its evaluations; walker-walk infopower-nwj 322.6 at 100k (4 seeds). For a
    # GPU: on a 2-core CPU the bf16 update is 1.46x slower than float32's (docs/PERF_NOTES.md).
    "stream": dict(envs_per_seed=16, collect_steps=31, eval_in_stream=True,
                   agent=dict(compute_dtype="bfloat16", scan_unroll=15, hoist_scan_grads=True)),
    # What `make run` runs: small but real, minutes on 2 CPU cores; prints returns, writes a curve
    # PNG and an eval video.
    # Networks about a quarter of the paper's width; updates dominate on CPU (about 2 s each here).
    "cpu-demo": dict(task="cartpole-balance", distractor="natural", env_steps=4_000,
                     episode_steps=100, prefill_episodes=3, updates_per_iter=5, batch_size=4,
                     seq_len=16, eval_every=1_000, sim_points=32, checkpoint_every=5, seeds=2,
                     agent=dict(encoder_channels=(16, 32, 64, 128), deter=64, stoch=16, rssm_hidden=64,
                                units=64, layers=2, critic_dim=32, horizon=10)),
}


# Fields holding a dict of sub-fields: an override merges into the base's dict key by key, so
# `--preset debug --agent scan_unroll=5` keeps the debug preset's tiny networks (it replaced them
# with the paper's sizes before).
MERGED_FIELDS = ("agent", "per_seed")


def merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
  """`base` with `overrides` on top; the MERGED_FIELDS' dicts are merged, not replaced."""
  out = dict(base)
  for key, value in overrides.items():
    if key in MERGED_FIELDS and isinstance(out.get(key), dict) and isinstance(value, dict):
      out[key] = {**out[key], **value}
    else:
      out[key] = value
  return out


def load(preset: str | None = None, **overrides) -> TrainConfig:
  """Preset (or paper defaults) with `overrides` applied (`merge`), checked."""
  base: dict[str, Any] = {}
  if preset is not None:
    if preset not in PRESETS:
      raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    base = dict(PRESETS[preset])
  return TrainConfig.from_dict(merge(base, overrides)).check()
