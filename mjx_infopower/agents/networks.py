"""Networks of the world model and the actor-critic, at the paper's sizes (appendix
sec:appendixtraining) by default: conv encoder 32/64/128/256 (kernel 4, stride 2), three dense
layers of 300 with ELU for every other model, and the bilinear critic z_hat^T W z with W 200x200.

`dtype` is the compute dtype (bf16 or f32); parameters are always f32 and every head returns f32.
"""

from __future__ import annotations

import functools
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjx_infopower.agents import conv

Dtype = Any


def preprocess(obs):
  """uint8 [..., H, W, 3] -> float32 in [-0.5, 0.5] (docs/INTERFACES.md convention)."""
  return jnp.asarray(obs, jnp.float32) / 255.0 - 0.5


def encoder_output_size(image_hw: Sequence[int], channels: Sequence[int], kernel: int) -> int:
  """Size of the flattened conv embedding for an image of `image_hw` (VALID padding, stride 2).

  Raises a ValueError naming the problem when the image is too small for the conv stack.
  """
  h, w = image_hw
  for i in range(len(channels)):
    h, w = (h - kernel) // 2 + 1, (w - kernel) // 2 + 1
    if h < 1 or w < 1:
      raise ValueError(f"image {tuple(image_hw)} too small for {len(channels)} convs of kernel "
                       f"{kernel} stride 2 (spatial size <1 after layer {i + 1}); "
                       "use fewer encoder_channels or larger images")
  return h * w * channels[-1]


def row_blocks(rows: int, chunks: int) -> int:
  """How many row blocks `weight_grad` splits `rows` into: the largest divisor of `rows` that is
  <= `chunks` (so the blocks are a reshape, no padding copy); 1 = no split."""
  return max((p for p in range(1, max(min(chunks, rows), 1) + 1) if rows % p == 0), default=1)


def weight_grad(x, g, chunks: int = 1):
  """A dense layer's weight gradient X^T G in float32, x [..., I] and g [..., J] with every leading
  index a row. chunks <= 1: one GEMM. chunks > 1: the rows cut into P = row_blocks(rows, chunks)
  blocks, their P products as one batched GEMM, then summed: split-K written out. For GEMMs whose
  I x J output (300-320 square here) gives the GPU few output tiles over a reduction of ~10^4-10^5
  rows (scripts/bench_matmul.py --dw-chunks). The same value to float summation order."""
  x2 = x.reshape(-1, x.shape[-1])
  g2 = g.reshape(-1, g.shape[-1]).astype(x2.dtype)
  p = row_blocks(x2.shape[0], chunks)
  if p <= 1:
    return jnp.dot(x2.T, g2, preferred_element_type=jnp.float32)
  xs, gs = x2.reshape(p, -1, x2.shape[-1]), g2.reshape(p, -1, g2.shape[-1])
  # 'pmi,pmj->pij' then a sum, not 'pmi,pmj->ij' (that is the one GEMM again)
  return jnp.einsum("pmi,pmj->pij", xs, gs, preferred_element_type=jnp.float32).sum(0)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def matmul(x, kernel, dw_chunks: int = 1):
  """x @ kernel whose kernel gradient is `weight_grad(x, g, dw_chunks)`; the input gradient and
  the value are the plain matmul's."""
  return x @ kernel


def _matmul_fwd(x, kernel, dw_chunks):
  return x @ kernel, (x, kernel)


def _matmul_bwd(dw_chunks, res, g):
  x, kernel = res
  return (g @ kernel.T).astype(x.dtype), weight_grad(x, g, dw_chunks).astype(kernel.dtype)


matmul.defvjp(_matmul_fwd, _matmul_bwd)


class PaddedDense(nn.Module):
  """nn.Dense's parameters (same names, shapes and init), computed at padded widths.

  Takes x [..., in_p] whose columns past `in_features` are zero and returns [..., out_p],
  out_p = conv.round_up(features, align), whose extra columns are exactly zero: the kernel and
  bias are padded with zeros for the matmul only. So a stack of these computes the unpadded network exactly (the
  padded products add zeros; ELU(0) = 0) while the GEMMs run at widths the GPU's tensor-core
  kernels take (bf16 rows of 300 are not 16-byte aligned: see scripts/bench_matmul.py). The
  gradients reach only the logical parameters (a pad's transpose is a slice).
  """
  features: int
  in_features: int
  align: int
  dtype: Dtype = jnp.float32
  dw_chunks: int = 1   # > 1: the kernel's gradient as `weight_grad`'s split (AgentConfig.dw_chunks)

  @nn.compact
  def __call__(self, x):
    kernel = self.param("kernel", nn.initializers.lecun_normal(), (self.in_features, self.features),
                        jnp.float32)
    bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
    out_p = conv.round_up(self.features, self.align)
    kernel = jnp.pad(kernel, ((0, x.shape[-1] - self.in_features), (0, out_p - self.features)))
    bias = jnp.pad(bias, (0, out_p - self.features))
    x, kernel = x.astype(self.dtype), kernel.astype(self.dtype)
    y = matmul(x, kernel, self.dw_chunks) if self.dw_chunks > 1 else x @ kernel
    return y + bias.astype(self.dtype)


class MLP(nn.Module):
  """`layers` dense layers of `units` with ELU, then a linear output of `out` features (f32).

  `align` > 1 computes every layer at widths rounded up to a multiple of it (PaddedDense): the
  same parameters and outputs, to float summation order; speed only (AgentConfig.dense_align).
  """
  out: int
  units: int = 300
  layers: int = 3
  dtype: Dtype = jnp.float32
  align: int = 0
  dw_chunks: int = 1   # with align > 1: PaddedDense.dw_chunks (plain nn.Dense layers ignore it)

  @nn.compact
  def __call__(self, x):
    x = x.astype(self.dtype)
    if self.align <= 1:
      for _ in range(self.layers):
        x = nn.elu(nn.Dense(self.units, dtype=self.dtype)(x))
      return nn.Dense(self.out, dtype=self.dtype)(x).astype(jnp.float32)
    widths = [x.shape[-1]] + [self.units] * self.layers + [self.out]
    pad_in = conv.round_up(widths[0], self.align) - widths[0]
    x = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, pad_in)])
    for i in range(self.layers + 1):   # named as nn.Dense auto-names them: one param tree
      x = PaddedDense(widths[i + 1], widths[i], self.align, self.dtype, self.dw_chunks,
                      name=f"Dense_{i}")(x)
      x = nn.elu(x) if i < self.layers else x
    return x[..., :self.out].astype(jnp.float32)


class Encoder(nn.Module):
  """Dreamer's conv encoder: uint8 [..., H, W, 3] -> [..., E]; VALID convs, stride 2, ReLU."""
  channels: Sequence[int] = (32, 64, 128, 256)
  kernel: int = 4
  dtype: Dtype = jnp.float32
  conv_impl: str = "patches"   # "patches" / "s2d": agents/conv.PatchConv (same params), strided
                               # or space-to-depth slices; "seedloop": conv.SeedLoopConv (the
                               # library conv, one per seed under vmap); "lax": nn.Conv
  in_align: int = 0            # seedloop: each conv's input channels zero-padded to a multiple
                               # of this (conv.SeedLoopConv.in_align; the first layer's 3). The
                               # patch forms need none: their matmul's K is kh * kw * C = 48

  @nn.compact
  def __call__(self, obs):
    lead = obs.shape[:-3]
    x = preprocess(obs).reshape((-1,) + obs.shape[-3:]).astype(self.dtype)
    k = (self.kernel, self.kernel)
    for i, c in enumerate(self.channels):
      if self.conv_impl in ("patches", "s2d"):
        layer = conv.PatchConv(c, k, strides=(2, 2), dtype=self.dtype, s2d=self.conv_impl == "s2d",
                               name=f"Conv_{i}")
      elif self.conv_impl == "seedloop":
        layer = conv.SeedLoopConv(c, k, strides=(2, 2), dtype=self.dtype, in_align=self.in_align,
                                  name=f"Conv_{i}")
      else:
        layer = nn.Conv(c, k, strides=(2, 2), padding="VALID", dtype=self.dtype, name=f"Conv_{i}")
      x = nn.relu(layer(x))
    return x.reshape(lead + (-1,))


class Decoder(nn.Module):
  """Mirror of the encoder for Dreamer's reconstruction (BA) term: [..., D] -> mean image
  [..., H, W, 3] in the preprocessed scale. Transposed convs (kernel 4, stride 2, SAME) double the
  spatial size from (H, W) / 2^n; H and W must be divisible by 2^n for n conv layers."""
  image_hw: Sequence[int]
  channels: Sequence[int] = (32, 64, 128, 256)
  kernel: int = 4
  dtype: Dtype = jnp.float32
  conv_impl: str = "patches"   # "patches" (also for "s2d"): conv.PatchConvTranspose (same
                               # params); "seedloop": conv.SeedLoopConv(transpose=True); "lax":
                               # nn.ConvTranspose (a grouped conv under vmap over seeds' weights)

  @nn.compact
  def __call__(self, feat):
    n = len(self.channels)
    h, w = self.image_hw
    if h % 2 ** n or w % 2 ** n:
      raise ValueError(f"decoder needs image sides divisible by 2^{n}, got {(h, w)}")
    h0, w0 = h // 2 ** n, w // 2 ** n
    lead = feat.shape[:-1]
    x = nn.Dense(h0 * w0 * self.channels[-1], dtype=self.dtype)(feat.astype(self.dtype))
    x = x.reshape((-1, h0, w0, self.channels[-1]))
    k = (self.kernel, self.kernel)
    outs = list(self.channels[:-1])[::-1] + [3]
    for i, c in enumerate(outs):
      # names as flax auto-named the nn.ConvTranspose layers, so both impls share one param tree
      if self.conv_impl == "seedloop":
        layer = conv.SeedLoopConv(c, k, strides=(2, 2), dtype=self.dtype, transpose=True,
                                  name=f"ConvTranspose_{i}")
      elif self.conv_impl in ("patches", "s2d"):
        layer = conv.PatchConvTranspose(c, k, strides=(2, 2), dtype=self.dtype,
                                        name=f"ConvTranspose_{i}")
      else:
        layer = nn.ConvTranspose(c, k, strides=(2, 2), padding="SAME", dtype=self.dtype,
                                 name=f"ConvTranspose_{i}")
      x = layer(x)
      if i < len(outs) - 1:
        x = nn.relu(x)
    return x.astype(jnp.float32).reshape(lead + (h, w, 3))


class BilinearCritic(nn.Module):
  """Critic of the contrastive bounds: f(z_i, o_j) = z_hat_j^T W z_i (appendix, W dim x dim).

  z_hat_j = Dense(dim)(encoder embedding of o_j); z_i = Dense(dim)(latent feature [stoch, deter]
  of step i), a learned 200-d projection of the 230-d feature so W is the paper's 200x200.
  Returns the score matrix S[i, j] (f32) over all N = B*T pairs: positives on the diagonal.

  `baseline_layers` > 0 adds b(z_i), an MLP of the latent (that many ELU layers of `dim`), to
  row i: f(z_i, o_j) = z_hat_j^T W z_i + b(z_i). InfoNCE is blind to it (a per-row constant
  cancels in its softmax); NWJ is not: its optimal critic is 1 + log p(o|z)/p(o) exactly, whose
  per-row level a bilinear form reaches only linearly in z. It is the learned baseline of Poole
  et al.'s TUBA bound (with a(z) = e^{1 - b(z)}), so NWJ stays a lower bound with it.
  """
  dim: int = 200
  dtype: Dtype = jnp.float32
  baseline_layers: int = 0

  @nn.compact
  def __call__(self, feat, embed):
    assert feat.ndim == 2 and embed.ndim == 2 and feat.shape[0] == embed.shape[0], (
        feat.shape, embed.shape)
    z = nn.Dense(self.dim, dtype=self.dtype, name="latent_proj")(feat.astype(self.dtype))
    z_hat = nn.Dense(self.dim, dtype=self.dtype, name="obs_proj")(embed.astype(self.dtype))
    w = self.param("W", nn.initializers.lecun_normal(), (self.dim, self.dim), jnp.float32)
    z, z_hat = z.astype(jnp.float32), z_hat.astype(jnp.float32)
    scores = z @ w.T @ z_hat.T   # S[i, j] = z_hat_j^T W z_i
    if self.baseline_layers:
      b = MLP(1, self.dim, self.baseline_layers, dtype=self.dtype, name="baseline")(feat)
      scores = scores + b.astype(jnp.float32)   # [N, 1]: b(z_i) on row i
    return scores


class GaussianHead(nn.Module):
  """MLP -> (mean, std) of a diagonal Gaussian; mean squashed by tanh when `tanh_mean` (actions in
  [-1, 1]). std = `fixed_std` when it is > 0 (the MLP then outputs only the mean, as Dreamer's
  unit-variance heads do), else learned: softplus(x) + min_std."""
  size: int
  units: int = 300
  layers: int = 3
  min_std: float = 0.1
  tanh_mean: bool = False
  fixed_std: float = 0.0
  dtype: Dtype = jnp.float32
  align: int = 0
  dw_chunks: int = 1

  @nn.compact
  def __call__(self, x):
    if self.fixed_std > 0:
      mean = MLP(self.size, self.units, self.layers, self.dtype, self.align, self.dw_chunks)(x)
      std = jnp.full(mean.shape, self.fixed_std, mean.dtype)
    else:
      out = MLP(2 * self.size, self.units, self.layers, self.dtype, self.align, self.dw_chunks)(x)
      mean, std = jnp.split(out, 2, axis=-1)
      std = nn.softplus(std) + self.min_std
    mean = jnp.tanh(mean) if self.tanh_mean else mean
    return mean, std


class Actor(nn.Module):
  """Dreamer's tanh-Gaussian actor: pre-tanh mean 5 tanh(m / 5), std softplus(s + raw_init) + min.

  Returns the pre-tanh (mean, std); see dists.tanh_gaussian_sample / tanh_gaussian_mode.
  """
  action_size: int
  units: int = 300
  layers: int = 3
  init_std: float = 5.0
  min_std: float = 1e-4
  mean_scale: float = 5.0
  dtype: Dtype = jnp.float32
  align: int = 0
  dw_chunks: int = 1

  @nn.compact
  def __call__(self, feat):
    out = MLP(2 * self.action_size, self.units, self.layers, self.dtype, self.align,
              self.dw_chunks)(feat)
    mean, std = jnp.split(out, 2, axis=-1)
    raw_init = jnp.log(jnp.expm1(self.init_std))
    mean = self.mean_scale * jnp.tanh(mean / self.mean_scale)
    return mean, nn.softplus(std + raw_init) + self.min_std
