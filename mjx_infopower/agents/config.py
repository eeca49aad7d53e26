"""Agent configuration: one typed dataclass with the paper's defaults, and the named variants.

Defaults follow the paper's appendix "Training details" (sec:appendixtraining) and, where the
paper says "same as Dreamer", Dreamer (Hafner et al. 2020). Variants are configs, not code forks:
`VARIANTS[name]` is an `AgentConfig`; `load(name, **overrides)` returns a copy with overrides.

| variant                  | obs bound  | emp. repr. | emp. policy | dual |
|--------------------------|------------|------------|-------------|------|
| `infopower-nwj` (default)| NWJ        | yes        | yes         | yes  |
| `infopower-nce`          | InfoNCE    | yes        | yes         | yes  |
| `infopower-nwj-nopolicy` | NWJ        | yes        | no          | yes  |
| `dreamer`                | BA (recon) | no         | no          | no   |
| `c-dreamer`              | InfoNCE    | no         | no          | no   |
| `nongenerative-dreamer`  | NWJ        | no         | no          | yes  |
| `inverse-only`           | none       | yes        | yes         | yes  |

What each reproduces in the paper:
- `infopower-nwj`: "InfoPower" in Fig. mainresult, Table levels, Table ablationmore "InfoPower NWJ".
- `infopower-nce`: "InfoPower-NCE" in Fig. ablations; Table ablationmore "InfoPower NCE".
- `infopower-nwj-nopolicy`: "InfoPower-NWJ - Policy" in Fig. ablations (empowerment in the
  representation only).
- `dreamer`: "Dreamer" in Fig. mainresult and Table levels; Table ablationmore "Dreamer" (BA).
- `c-dreamer`: "C-Dreamer" in Fig. mainresult and Table levels; Table ablationmore
  "Contrastive-Dreamer" (NCE).
- `nongenerative-dreamer`: Table ablationmore "NonGenerative-Dreamer" (NWJ; InfoPower without
  the empowerment objective).
- `inverse-only`: Table ablationmore "Inverse only" (InfoPower without the I(O;Z) term).

Paper references are LaTeX labels of infopower.tex: Fig. mainresult is the main comparison on
natural-video distractors (the appendix calls it Figure 5), Fig. ablations the NWJ/NCE/-Policy
ablations, Table ablationmore the appendix's extra ablations on Walker Stand (L3 distractors).

Paper notes: the appendix lists encoder channels "32, 65, 128, 256"; 65 is a typo for 64 (Dreamer's
32/64/128/256), which is what we use. "dual" means the Lagrangian of sec:practical with lambda
updated by dual descent; without it lambda stays at 1 and the model maximises the plain sum of
terms, as Dreamer's ELBO and CVRL's contrastive objective do.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import warnings
from typing import Optional

OBS_BOUNDS = ("nwj", "nce", "ba", "none")
CONTRASTIVE_BOUNDS = ("nwj", "nce")   # the bounds with a critic and negatives
DTYPES = ("float32", "bfloat16")
CONV_IMPLS = ("auto", "patches", "s2d", "seedloop", "lax")
INVERSE_FEATURES = ("full", "stoch")   # what the inverse-dynamics model sees of a latent state


def resolve_conv_impl(impl: str, part: str = "encoder") -> str:
  """The conv form "auto" stands for, for the encoder's convs (`part="encoder"`) or the decoder's
  transposed convs (`part="decoder"`). On a GPU the encoder's is "seedloop", where it measured
  fastest (NVIDIA H200, infopower-nwj f32: 97.6 seed-updates/s at 8 seeds against the patches'
  69.7, and cuDNN's convs 57.1 updates/s at one seed against 43.6; BENCHMARKS.md, twenty-seventh
  session), and the decoder's "patches": dreamer at 4 seeds took 339 ms per update with both in
  the seed loop against 99.7 ms with both as patches (H200, twenty-ninth session). Elsewhere both
  are "patches" (on the CPU seedloop was 1.3x slower under vmap). Speed only: every form computes
  nn.Conv's values (tests/test_conv.py)."""
  if part not in ("encoder", "decoder"):
    raise ValueError(f"part must be 'encoder' or 'decoder', got {part!r}")
  if impl != "auto":
    return impl
  return "seedloop" if _gpu() and part == "encoder" else "patches"


AUTO = -1   # dense_align / conv_in_align: the value measured fastest on this backend


def _gpu() -> bool:
  import jax  # pylint: disable=g-import-not-at-top  (the config module stays jax-free to import)
  return jax.default_backend() == "gpu"


def resolve_dense_align(align: int) -> int:
  """The MLP width alignment AUTO stands for: 64 on a GPU, where it measured faster in both
  dtypes (NVIDIA H200, infopower-nwj, one seed / 8 seeds, hoisted scan grads: bf16 + scan unroll
  15 101.7 -> 116.3 updates/s and 149.6 -> 171.9 seed-updates/s; f32 60.4 -> 61.3 and 99.3 ->
  103.5; BENCHMARKS.md, thirty-ninth session), 0 (off) elsewhere. Speed only: the same network."""
  return (64 if _gpu() else 0) if align == AUTO else align


def resolve_conv_in_align(align: int, compute_dtype: str) -> int:
  """The encoder's input-channel alignment AUTO stands for: 8 on a GPU in bfloat16 (cuDNN's
  tensor-core convs; H200, with dense_align 64: 116.3 -> 118.1 updates/s at one seed, 171.9 ->
  176.9 seed-updates/s at 8), 0 elsewhere (float32 not measured; on the CPU it was 2x slower)."""
  if align != AUTO:
    return align
  return 8 if _gpu() and compute_dtype == "bfloat16" else 0


@dataclasses.dataclass(frozen=True)
class AgentConfig:
  """Everything static about an agent. Traced hyperparameters (empowerment weight, c0) are copied
  into the TrainState at init, so a caller can vmap them; the values here are their defaults."""

  # --- networks (appendix sec:appendixtraining) ---
  encoder_channels: tuple = (32, 64, 128, 256)   # 4 convs, kernel 4, stride 2 ("65" is a typo)
  encoder_kernel: int = 4
  deter: int = 200          # GRU deterministic state
  stoch: int = 30           # Gaussian stochastic state (prior and posterior)
  rssm_hidden: int = 200    # Dreamer's RSSM hidden layers
  units: int = 300          # "all other models: three dense layers of 300 with ELU"
  layers: int = 3
  critic_dim: int = 200     # bilinear critic: z_hat^T W z with W critic_dim x critic_dim
  critic_baseline_layers: int = 0   # > 0: + b(z), an MLP of the latent (networks.BilinearCritic);
                                    # 0 = the paper's bilinear critic
  nwj_shift: float = 0.0    # a constant added to the critic's scores inside NWJ: f = 1 + g makes
                            # the bound 1 + E_p[g] - E_q[e^g], whose optimal g is log p(o|z)/p(o)
                            # with no level to learn (the raw critic must first climb to NWJ's
                            # 1 + log ratio; bounds.nwj). Still a lower bound for any critic.
                            # 0 = the paper's NWJ as written; ignored by the other bounds
  negative_window: int = 0  # > 0: frames of the positive's own sequence within this many steps
                            # are not negatives (bounds.same_sequence_window); 0 = the paper's
                            # every other observation of the B x T batch
  min_std: float = 0.1      # RSSM stochastic std floor (Dreamer)
  inverse_std: float = 1.0  # std of the inverse-dynamics Gaussian q(a_{t-1}|z_t,z_{t-1}): fixed at 1
                            # like Dreamer's reward head; 0 = learned, floored at inverse_min_std
                            # (README "Decisions": learned, its bonus swamped the task reward)
  inverse_min_std: float = 0.05
  inverse_features: str = "full"  # what q(a_{t-1} | z_t, z_{t-1}) sees of each latent: "full"
                                  # ([stoch, deter], the heads' feature) | "stoch" (the stochastic
                                  # state alone). deter_t is a function of a_{t-1} (the GRU's
                                  # input), so from "full" the action is decoded almost exactly
                                  # and log q sits at its ceiling (walker: -5.52 = 6 x -0.92);
                                  # "stoch" asks the sampled state to carry it
  actor_init_std: float = 5.0    # Dreamer's tanh-Gaussian actor (mean 5 tanh(m/5), softplus std)
  actor_min_std: float = 1e-4

  # --- representation objective (sec:contrastive, sec:practical) ---
  obs_bound: str = "nwj"    # "nwj" | "nce" | "ba" (Dreamer's reconstruction) | "none"
  empowerment_repr: bool = True   # inverse-dynamics log-lik + policy entropy inside C_t
  dual: bool = True         # Lagrangian with dual descent on lambda; False: lambda fixed at 1
  free_nats: float = 1.0    # KL clipped below at 1 nat (mean over B x T; DreamerV2's value).
                            # Dreamer's 3 left the KL of contrastive models below it (no
                            # gradient: the prior never trained); `dreamer` keeps 3
  free_nats_prior: bool = False  # Dreamer's form: below free_nats neither side gets a gradient.
                                 # True: the prior keeps learning below free_nats (only the
                                 # posterior is freed; bounds.kl_free_nats_prior_trained), which
                                 # stopped the contrastive term from learning (README "Decisions")
  prior_head_always: bool = False  # Dreamer's form with the prior's head (deter -> prior stats,
                                 # the part imagination samples from) trained on
                                 # KL(sg(post) || prior(sg(deter))) on the updates whose KL is
                                 # below free_nats too; nothing else gets that gradient (but the
                                 # trained head lowers the KL, so the free-nats gate opens for the
                                 # posterior less often). The contrastive runs' KL sat below 1 nat
                                 # on most updates (docs/PERF_NOTES.md, forty-second session),
                                 # leaving the head untrained there
  c0: float = 1000.0        # constraint level: sum_t C_t >= c0, per sequence (see world_model.py)
  lambda_init: float = 1.0
  dual_lr: float = 1e-3     # lambda <- clip(lambda - dual_lr * (C - c0), 0, lambda_max)
  lambda_max: float = 1.0   # c0 is out of reach on these tasks, so lambda sits at this cap: the
                            # weight of C against I(O;Z). 10 (and 100) stopped learning (README
                            # "Decisions"; docs/PERF_NOTES.md, the point-mass check)

  # --- behaviour (sec:practical "Planning objective"; Dreamer eq. 6) ---
  horizon: int = 15
  discount: float = 0.99
  lambda_: float = 0.95
  empowerment_policy: bool = True  # add weight * log q(a|z',z) (- log pi) to the imagined reward
  empowerment_weight: float = 1.0
  policy_entropy: bool = False     # False: the policy's bonus is log q(a | z', z), the paper's
                                   # value estimate; True: minus log pi too (the bound's H(pi))
  empowerment_center: bool = True  # the policy's bonus drops log q's constant, the fixed-std
                                   # Gaussian's log-normaliser -A (log inverse_std + log(2 pi) / 2),
                                   # so it is <= 0 with 0 at a perfect prediction. No action's
                                   # gradient changes; the value net no longer has to learn an
                                   # offset of -0.92 A / (1 - discount) nats first (walker: -550,
                                   # ~40k env steps). Walker-walk nwj at 100k: 235 centred, 129 not
                                   # (README "Decisions"); False = the paper's bonus as written
  expl_noise: float = 0.3   # Dreamer's Gaussian exploration noise on the action

  # --- optimisation ---
  model_lr: float = 6e-4
  actor_lr: float = 8e-5
  value_lr: float = 8e-5
  grad_clip: float = 100.0
  adam_eps: float = 1e-5

  # --- compute ---
  compute_dtype: str = "float32"  # "bfloat16": activations in bf16, params and losses in f32
  scan_unroll: int = 1            # lax.scan unroll of the time / imagination loops (speed only)
  hoist_scan_grads: bool = False  # the weight gradients of the Dense layers inside the observe
                                  # and imagine scans as one GEMM over the stacked steps after
                                  # the backward loop, not one per step (agents/scan_grads.py;
                                  # speed only: fewer kernels per step, same values to float
                                  # summation order)
  value_once: bool = True         # the value net's forward on the imagined states run once for
                                  # the actor's returns and the value loss, a custom VJP routing
                                  # each gradient (behavior.actor_and_critic_view); False: two
                                  # forwards, Dreamer's form and the reference. Speed only: the
                                  # same values, gradients to float summation order
  trim_last_reward: bool = True   # the imagined reward and empowerment bonus computed on states
                                  # 1..H-1 only, the ones the lambda-returns read (V(z_H)
                                  # bootstraps); False: on 1..H too, Dreamer's form and the
                                  # reference. The same loss and gradients to float summation
                                  # order; behavior/reward and behavior/empowerment then average
                                  # over H-1 states, not H
  dense_align: int = AUTO         # > 1: the MLPs (heads, actor, value) compute at widths rounded
                                  # up to a multiple of this (zero-padded: the same parameters
                                  # and values, to float summation order; networks.PaddedDense).
                                  # Speed only: bf16 rows of 300 are not 16-byte aligned and ran
                                  # ~4x slower per FLOP than 320 on an H200 (bench_matmul.py).
                                  # hoist_scan_grads hoists these padded layers too. AUTO
                                  # (-1): resolve_dense_align (64 on a GPU, 0 = off elsewhere)
  dw_chunks: int = 1              # > 1: each weight gradient X^T G of the padded MLP layers
                                  # (dense_align > 1) and of the hoisted scan gradients computed
                                  # as the sum of up to this many row blocks' products (one
                                  # batched GEMM, then a sum; networks.weight_grad): split-K by
                                  # hand for the ~10^4-10^5-row reductions into 300-320-square
                                  # outputs (bench_matmul.py --dw-chunks). Speed only: the same
                                  # values to float summation order. 1 = one GEMM each
  conv_in_align: int = AUTO       # > 1: the seedloop encoder's convs take their input channels
                                  # zero-padded to a multiple of this (the first layer's 3 -> 8
                                  # at 8: cuDNN's bf16 tensor-core kernels; the same params and
                                  # values; conv.SeedLoopConv.in_align). Speed only; no effect on
                                  # the patch forms. AUTO: resolve_conv_in_align (8 on a GPU in
                                  # bfloat16, 0 elsewhere)
  conv_impl: str = "auto"         # encoder convs and decoder transposed convs: "auto"
                                  # (resolve_conv_impl: on a GPU the encoder's seedloop and the
                                  # decoder's patches, patches elsewhere) |
                                  # "patches" (slices + matmul, fast under seed vmap on the CPU;
                                  # agents/conv.py) | "s2d" (the encoder's patches from
                                  # contiguous space-to-depth slices, decoder as "patches") |
                                  # "seedloop" (the library convs, transposed ones too, looped
                                  # over seeds under vmap: conv.seedloop_conv) | "lax" (nn.Conv /
                                  # nn.ConvTranspose, the reference)

  def __post_init__(self):
    if self.obs_bound not in OBS_BOUNDS:
      raise ValueError(f"obs_bound must be one of {OBS_BOUNDS}, got {self.obs_bound!r}")
    if self.compute_dtype not in DTYPES:
      raise ValueError(f"compute_dtype must be one of {DTYPES}, got {self.compute_dtype!r}")
    if self.conv_impl not in CONV_IMPLS:
      raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {self.conv_impl!r}")
    if self.obs_bound == "none" and not self.empowerment_repr:
      raise ValueError("obs_bound='none' without empowerment_repr leaves no representation loss")
    if self.empowerment_policy and not self.empowerment_repr:
      raise ValueError("empowerment_policy needs the inverse model, i.e. empowerment_repr=True")
    if self.critic_baseline_layers < 0:
      raise ValueError(f"critic_baseline_layers must be >= 0, got {self.critic_baseline_layers}")
    if self.negative_window < 0:
      raise ValueError(f"negative_window must be >= 0, got {self.negative_window}")
    # options a variant's objective ignores: a warning, not an error, so one sweep can set them
    # for every variant it runs
    if self.critic_baseline_layers and self.obs_bound != "nwj":
      why = ("InfoNCE cancels a per-row constant, so b(z) gets no gradient"
             if self.obs_bound == "nce" else "this variant has no critic")
      warnings.warn(f"critic_baseline_layers={self.critic_baseline_layers} has no effect with "
                    f"obs_bound={self.obs_bound!r}: {why}", stacklevel=3)
    if not math.isfinite(self.nwj_shift):
      raise ValueError(f"nwj_shift must be finite, got {self.nwj_shift}")
    if self.nwj_shift and self.obs_bound != "nwj":
      warnings.warn(f"nwj_shift={self.nwj_shift} has no effect with obs_bound={self.obs_bound!r}",
                    stacklevel=3)
    if self.negative_window and self.obs_bound not in CONTRASTIVE_BOUNDS:
      warnings.warn(f"negative_window={self.negative_window} has no effect with "
                    f"obs_bound={self.obs_bound!r}: it has no contrastive negatives", stacklevel=3)
    if self.prior_head_always and self.free_nats_prior:
      raise ValueError("prior_head_always is for Dreamer's free-nats form; free_nats_prior=True "
                       "already trains the prior below the free nats")
    if self.inverse_std < 0:
      raise ValueError(f"inverse_std must be >= 0 (0 = learned), got {self.inverse_std}")
    if self.inverse_features not in INVERSE_FEATURES:
      raise ValueError(f"inverse_features must be one of {INVERSE_FEATURES}, "
                       f"got {self.inverse_features!r}")
    if self.empowerment_center and self.inverse_std == 0:
      raise ValueError("empowerment_center (on by default) needs a fixed inverse_std: with a "
                       "learned std (inverse_std=0) log q's normaliser depends on the state; "
                       "set empowerment_center=false with it")
    if self.empowerment_center and not self.empowerment_policy:
      warnings.warn("empowerment_center has no effect without empowerment_policy: no bonus "
                    "enters the imagined reward", stacklevel=3)
    for name in ("deter", "stoch", "rssm_hidden", "units", "layers", "critic_dim", "horizon",
                 "scan_unroll", "dw_chunks"):
      if getattr(self, name) < 1:
        raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
    if self.horizon < 2:   # the lambda-returns cover imagined states 1..H-1, V(z_H) bootstraps
      raise ValueError(f"horizon must be >= 2 (the returns cover imagined states 1..H-1), "
                       f"got {self.horizon}")
    if self.dense_align < AUTO:
      raise ValueError(f"dense_align must be >= 0 (0 = off) or {AUTO} (auto), got {self.dense_align}")
    if self.conv_in_align < AUTO:
      raise ValueError(f"conv_in_align must be >= 0 (0 = off) or {AUTO} (auto), got {self.conv_in_align}")
    if not self.encoder_channels:
      raise ValueError("encoder_channels must name at least one conv layer")
    if not 0.0 <= self.lambda_ <= 1.0 or not 0.0 < self.discount <= 1.0:
      raise ValueError(f"need 0 <= lambda_ <= 1 and 0 < discount <= 1, "
                       f"got {self.lambda_}, {self.discount}")

  def replace(self, **overrides) -> "AgentConfig":
    unknown = set(overrides) - {f.name for f in dataclasses.fields(self)}
    if unknown:
      raise TypeError(f"unknown AgentConfig fields: {sorted(unknown)}")
    if "encoder_channels" in overrides:
      overrides["encoder_channels"] = tuple(overrides["encoder_channels"])
    for name, value in overrides.items():   # the type of the field's current value
      current = getattr(self, name)
      number = not isinstance(value, bool) and isinstance(
          value, numbers.Integral if isinstance(current, int) else numbers.Real)
      ok = (isinstance(value, bool) if isinstance(current, bool) else
            number if isinstance(current, (int, float)) else isinstance(value, type(current)))
      if not ok:
        raise TypeError(f"AgentConfig.{name} must be {type(current).__name__}, got {value!r}")
    return dataclasses.replace(self, **overrides)


_BASE = AgentConfig()
# No policy bonus, so nothing to centre (empowerment_center would only warn).
_NO_POLICY = dict(empowerment_policy=False, empowerment_center=False)
VARIANTS: dict[str, AgentConfig] = {
    "infopower-nwj": _BASE,
    "infopower-nce": _BASE.replace(obs_bound="nce"),
    "infopower-nwj-nopolicy": _BASE.replace(**_NO_POLICY),
    "dreamer": _BASE.replace(obs_bound="ba", empowerment_repr=False, dual=False, free_nats=3.0,
                             **_NO_POLICY),
    "c-dreamer": _BASE.replace(obs_bound="nce", empowerment_repr=False, dual=False, **_NO_POLICY),
    "nongenerative-dreamer": _BASE.replace(empowerment_repr=False, **_NO_POLICY),
    "inverse-only": _BASE.replace(obs_bound="none"),
}

# Small sizes for CPU tests and smoke runs (16x16 or 32x32 images).
DEBUG_OVERRIDES = dict(encoder_channels=(8, 16), deter=16, stoch=4, rssm_hidden=16, units=16,
                       layers=2, critic_dim=8, horizon=3)


def load(name: str, overrides: Optional[dict] = None) -> AgentConfig:
  """Variant `name` with `overrides` (a dict of AgentConfig fields) applied."""
  if name not in VARIANTS:
    raise KeyError(f"unknown agent variant {name!r}; known: {sorted(VARIANTS)}")
  return VARIANTS[name].replace(**(overrides or {}))
