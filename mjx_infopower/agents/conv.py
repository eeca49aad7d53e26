"""Convolution as patch extraction + matmul: the fast path for convs vmapped over seeds.

Why: `jax.vmap` over per-seed conv weights lowers each `lax.conv_general_dilated` to a grouped
convolution (`feature_group_count` = seeds). On an H100 (docs/PERF_NOTES.md) cuDNN ran the
vmapped encoder so slowly that 8 vmapped seeds were slower per seed than one. Written as strided
slices (patch extraction, weight-free, so vmap folds seeds into the batch) and one `dot_general`
with the kernel, a vmapped conv becomes a batched matmul, which XLA runs at full speed.

`PatchConv` has exactly `flax.linen.Conv`'s parameters (`kernel` [kh, kw, C, O], `bias` [O]) and
semantics for NHWC inputs with VALID padding, so the two are interchangeable and
tests/test_conv.py checks they agree on fresh random inputs. Cost: the patches tensor is
kh*kw/stride^2 (4x for the encoder's kernel 4, stride 2) the size of the layer's input.

`PatchConvTranspose` does the same for the decoder's `nn.ConvTranspose` (SAME padding, which
lowers to a conv with lhs_dilation, also grouped under vmap): a sub-pixel decomposition into the
stride^2 output phases, one matmul with the kernel and weight-free shifts and sums.

`SeedLoopConv` is the other way round: it keeps the library conv (no patches) and gives it a vmap
rule that loops over the seeds' weights instead of grouping them (`seedloop_conv`, both
directions of the conv and its gradients; `conv_impl="seedloop"`).

The default, `conv_impl="auto"` (`config.resolve_conv_impl`), is the seed loop for the encoder on
a GPU (on an H200 it beat the patches by 40% at 8 seeds), the patches for the decoder there (the
seed-looped transposed convs made dreamer's update 3.4x slower at 4 seeds), and the patches for
both on the CPU.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import custom_batching


def extract_patches(x: jax.Array, kernel: tuple[int, int], stride: tuple[int, int],
                    ones: bool = False) -> jax.Array:
  """[..., H, W, C] -> [..., Ho, Wo, kh * kw * C (+ 1)], VALID padding; feature order (kh, kw, C),
  then a constant 1 feature when `ones` (for a bias folded into the matmul).

  Built from kh * kw strided slices, so it has no weights and vmaps by folding batch axes.
  """
  kh, kw = kernel
  sh, sw = stride
  h, w = x.shape[-3], x.shape[-2]
  ho, wo = (h - kh) // sh + 1, (w - kw) // sw + 1
  if ho < 1 or wo < 1:
    raise ValueError(f"input {x.shape[-3:]} is smaller than the kernel {kernel}")
  cols = []
  for i in range(kh):
    for j in range(kw):
      cols.append(x[..., i:i + sh * (ho - 1) + 1:sh, j:j + sw * (wo - 1) + 1:sw, :])
  if ones:
    cols.append(jnp.ones(cols[0].shape[:-1] + (1,), x.dtype))
  return jnp.concatenate(cols, axis=-1)


def conv2d_patches(x: jax.Array, kernel: jax.Array, stride: tuple[int, int]) -> jax.Array:
  """VALID NHWC convolution of x [..., H, W, C] with kernel [kh, kw, C, O] (HWIO), no bias."""
  kh, kw, c, o = kernel.shape
  assert x.shape[-1] == c, (x.shape, kernel.shape)
  patches = extract_patches(x, (kh, kw), stride)
  return jnp.einsum("...k,ko->...o", patches, kernel.reshape(kh * kw * c, o))


def conv2d_patches_bias(x: jax.Array, kernel: jax.Array, bias: jax.Array,
                        stride: tuple[int, int]) -> jax.Array:
  """conv2d_patches(x, kernel, stride) + bias, with the bias as one more row of the matmul's
  weights (patches carry a constant 1 feature). Same values; the bias gradient then comes out of
  the weight-gradient matmul instead of a separate sum over batch and pixels, a reduction that
  XLA:GPU ran ~30x below memory bandwidth once vmap put a seed axis in front (PERF_NOTES.md)."""
  kh, kw, c, o = kernel.shape
  assert x.shape[-1] == c and bias.shape == (o,), (x.shape, kernel.shape, bias.shape)
  patches = extract_patches(x, (kh, kw), stride, ones=True)
  weights = jnp.concatenate([kernel.reshape(kh * kw * c, o), bias[None]], axis=0)
  return jnp.einsum("...k,ko->...o", patches, weights)


def space_to_depth_conv(x: jax.Array, kernel: jax.Array, bias: jax.Array) -> jax.Array:
  """conv2d_patches_bias(x, kernel, bias, (2, 2)) for an even kernel [2m, 2m, C, O], by
  space-to-depth: x [..., H, W, C] -> y [..., H', W', 4C] (2x2 pixel blocks, features (a, b, C)),
  then the stride-1 m x m VALID conv of y with the kernel regrouped as K'[p, q, (a, b, C), O] =
  K[2p + a, 2q + b, C, O], as patches + one matmul. Same values and FLOPs as the strided patches;
  the patches are the same size, but every slice is contiguous (stride 1) instead of strided in
  H and W. The rows and columns of x that no output reads (odd H or W) are dropped first."""
  kh, kw, c, o = kernel.shape
  if kh % 2 or kw % 2:
    raise ValueError(f"space_to_depth_conv needs an even kernel, got {(kh, kw)}")
  mh, mw = kh // 2, kw // 2
  h, w = x.shape[-3], x.shape[-2]
  ho, wo = (h - kh) // 2 + 1, (w - kw) // 2 + 1
  if ho < 1 or wo < 1:
    raise ValueError(f"input {x.shape[-3:]} is smaller than the kernel {(kh, kw)}")
  hs, ws = ho + mh - 1, wo + mw - 1                      # blocks the outputs read
  lead = x.shape[:-3]
  nl = len(lead)
  y = x[..., :2 * hs, :2 * ws, :].reshape(lead + (hs, 2, ws, 2, c))
  y = jnp.moveaxis(y, nl + 1, nl + 2).reshape(lead + (hs, ws, 4 * c))
  k2 = kernel.reshape(mh, 2, mw, 2, c, o).transpose(0, 2, 1, 3, 4, 5).reshape(mh, mw, 4 * c, o)
  return conv2d_patches_bias(y, k2, bias, (1, 1))


def round_up(n: int, align: int) -> int:
  """n rounded up to a multiple of `align` (n itself for align <= 1): the padded widths of
  SeedLoopConv.in_align and of networks.PaddedDense (AgentConfig.dense_align)."""
  return n if align <= 1 else -(-n // align) * align


class _PatchConvBase(nn.Module):
  """The fields and parameters of flax's nn.Conv / nn.ConvTranspose that the patch convs keep."""
  features: int
  kernel_size: tuple[int, int]
  strides: tuple[int, int] = (1, 1)
  dtype: Any = None
  param_dtype: Any = jnp.float32
  kernel_init: Any = nn.initializers.lecun_normal()
  bias_init: Any = nn.initializers.zeros_init()

  def _params(self, x):
    """(x, kernel [kh, kw, C, O], bias [O]) cast to the compute dtype."""
    kh, kw = self.kernel_size
    kernel = self.param("kernel", self.kernel_init, (kh, kw, x.shape[-1], self.features), self.param_dtype)
    bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
    dtype = self.dtype or jnp.result_type(x, kernel)
    return x.astype(dtype), kernel.astype(dtype), bias.astype(dtype)


class PatchConv(_PatchConvBase):
  """Drop-in for `nn.Conv(features, kernel_size, strides, padding="VALID")` on NHWC inputs.

  fold_bias: add the bias inside the matmul (conv2d_patches_bias) rather than after it.
  s2d: stride 2 and an even kernel by space_to_depth_conv (contiguous slices; bias folded)."""
  fold_bias: bool = True
  s2d: bool = False

  @nn.compact
  def __call__(self, x):
    x, kernel, bias = self._params(x)
    if self.s2d:
      if tuple(self.strides) != (2, 2) or not self.fold_bias:
        raise ValueError("s2d needs strides (2, 2) and fold_bias")
      return space_to_depth_conv(x, kernel, bias)
    if self.fold_bias:
      return conv2d_patches_bias(x, kernel, bias, tuple(self.strides))
    return conv2d_patches(x, kernel, tuple(self.strides)) + bias


# --- the conv as one library conv per seed: a vmap rule that loops instead of grouping -----------
#
# Under `vmap` over per-seed weights, lax.conv_general_dilated (and lax.conv_transpose, the
# decoder's) becomes one grouped convolution (feature_group_count = seeds), the form cuDNN ran
# slowly (module docstring). `seedloop_conv` keeps the library conv (cuDNN's implicit GEMM on a
# GPU, which never writes patches) and changes only its batching: where the weights carry a
# vmapped axis, the rule runs one plain conv per index of that axis (a fully unrolled scan up to
# _UNROLL_MAX seeds, a rolled one beyond); where only the input does (e.g. one agent's weights
# over many envs), it folds that axis into the conv's batch. The backward pass (custom_vjp) is two
# more such ops, the input gradient (a transposed conv) and the weight + bias gradient, so
# vmap(grad(...)) loops the same way.

_DN = ("NHWC", "HWIO", "NHWC")
_UNROLL_MAX = 32


def _conv_plain(x, kernel, strides, transpose=False):
  """nn.Conv's VALID conv, or (transpose) nn.ConvTranspose's SAME lax.conv_transpose, no bias."""
  if transpose:
    return jax.lax.conv_transpose(x, kernel, strides, "SAME", dimension_numbers=_DN)
  return jax.lax.conv_general_dilated(x, kernel, strides, "VALID", dimension_numbers=_DN)


def _looping(fn, foldable):
  """fn(*args) -> array, as a custom_vmap whose rule loops over the vmapped axis, or folds it
  into axis 0 of args[0] (and of the output) when `foldable(in_batched)`. The rule calls the
  custom_vmap function itself, so vmaps outside it apply their own rule in turn."""
  op = custom_batching.custom_vmap(fn)

  @op.def_vmap
  def rule(axis_size, in_batched, *args):
    if foldable(in_batched):
      x = args[0]
      y = op(x.reshape((-1,) + x.shape[2:]), *args[1:])
      return y.reshape((axis_size, -1) + y.shape[1:]), True
    args = [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip(args, in_batched)]
    unroll = True if axis_size <= _UNROLL_MAX else 8
    _, ys = jax.lax.scan(lambda c, a: (c, op(*a)), None, args, unroll=unroll)
    return ys, True
  return op


@functools.lru_cache(maxsize=None)
def _seedloop_ops(transpose, strides, in_hw, kernel_shape):
  """(forward, input gradient, weight + bias gradient) for one layer's static shapes."""
  h, w = in_hw
  plain = functools.partial(_conv_plain, strides=strides, transpose=transpose)

  def forward(x, kernel, bias):
    return plain(x, kernel) + bias

  def grad_x(g, kernel):
    x0 = jnp.zeros((g.shape[0], h, w, kernel_shape[2]), g.dtype)
    return jax.vjp(lambda x: plain(x, kernel), x0)[1](g)[0]      # linear in x: x0 is unused

  def grad_w(x, g):
    dk = jax.vjp(lambda k: plain(x, k), jnp.zeros(kernel_shape, x.dtype))[1](g)[0]
    return jnp.concatenate([dk.reshape(-1), jnp.sum(g, axis=(0, 1, 2)).astype(dk.dtype)])

  weights_shared = lambda b: b[0] and not any(b[1:])   # input batched, weights not: fold
  return (_looping(forward, weights_shared), _looping(grad_x, weights_shared),
          _looping(grad_w, lambda b: False))


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def seedloop_conv(x: jax.Array, kernel: jax.Array, bias: jax.Array, strides: tuple[int, int],
                  transpose: bool = False) -> jax.Array:
  """VALID NHWC conv of x [N, H, W, C] with kernel [kh, kw, C, O] plus bias [O] (nn.Conv's
  values), or with `transpose` nn.ConvTranspose's (SAME, kernel not flipped), batched by looping
  over per-seed weights rather than grouping (see above)."""
  fwd, _, _ = _seedloop_ops(transpose, tuple(strides), x.shape[1:3], kernel.shape)
  return fwd(x, kernel, bias)


def _seedloop_fwd(x, kernel, bias, strides, transpose):
  return seedloop_conv(x, kernel, bias, strides, transpose), (x, kernel)


def _seedloop_bwd(strides, transpose, res, g):
  x, kernel = res
  _, grad_x, grad_w = _seedloop_ops(transpose, tuple(strides), x.shape[1:3], kernel.shape)
  flat = grad_w(x, g)
  n = int(np.prod(kernel.shape))
  return grad_x(g, kernel), flat[:n].reshape(kernel.shape), flat[n:]


seedloop_conv.defvjp(_seedloop_fwd, _seedloop_bwd)


class SeedLoopConv(_PatchConvBase):
  """Drop-in for `nn.Conv(features, kernel_size, strides, padding="VALID")` on [N, H, W, C]
  inputs (same params), or with `transpose` for `nn.ConvTranspose(..., padding="SAME")`, by
  seedloop_conv: the library conv, looped over seeds under vmap.

  in_align > 1: the conv runs on C rounded up to a multiple of it, x and the kernel's input
  channels zero-padded (the same params and values; the pads' transposes slice the gradients).
  Speed only: on an H100 cuDNN ran the encoder's first conv (C = 3, bf16) with a generic engine
  (`convolve_common_engine_float_NHWC`, ~15 TFLOP/s: 0.48 ms a seed, thirty-sixth session's
  trace); its tensor-core kernels want C a multiple of 8 (AgentConfig.conv_in_align)."""
  transpose: bool = False
  in_align: int = 0

  @nn.compact
  def __call__(self, x):
    x, kernel, bias = self._params(x)
    if x.ndim != 4:
      raise ValueError(f"SeedLoopConv takes [N, H, W, C] inputs, got {x.shape}")
    pad = round_up(x.shape[-1], self.in_align) - x.shape[-1]
    if pad:
      x = jnp.pad(x, ((0, 0),) * 3 + ((0, pad),))
      kernel = jnp.pad(kernel, ((0, 0), (0, 0), (0, pad), (0, 0)))
    return seedloop_conv(x, kernel, bias, tuple(self.strides), self.transpose)


# --- transposed convolution: sub-pixel (phase) decomposition + matmul ---------------------------
#
# flax's nn.ConvTranspose(padding="SAME", transpose_kernel=False) is lax.conv_transpose, i.e.
# conv_general_dilated(x, K, window_strides=1, lhs_dilation=s, padding=(pa, pb)) with pa from
# lax's `_conv_transpose_padding(k, s, "SAME")` and no kernel flip. Per spatial dimension, with xd
# the input dilated by s (xd[s * i] = x[i], zeros between):
#   y[o] = sum_{t < k} K[t] xd[o + t - pa],     o < n * s  (SAME: output length n * s).
# Write o = s * q + r (phase r < s): only taps with (r + t - pa) % s == 0 hit a non-zero of xd, at
# x[q + d] with d = (r + t - pa) // s. So phase r is a stride-1 conv of the undilated x with the
# sub-kernel {t : t = pa - r (mod s)} (k=4, s=2: 2 taps per dimension, 2x2 per phase), which
# needs no dilated input and no multiplications by its zeros. Two ways to run it: "phases", per
# phase patches of x times its sub-kernel; "col2im", the products z[i, t] = x[i] K[t] first (one
# matmul with x as it is), then y[s q + r] = sum over the phase's taps of z[q + d_t, t].


def _same_pad_before(k: int, s: int) -> int:
  """lax.conv_transpose's leading padding of the dilated input for "SAME" (jax's
  `_conv_transpose_padding`; the trailing padding, k + s - 2 - pa, is implied by the n*s output)."""
  if s > k - 1:
    return k - 1
  return -(-(k + s - 2) // 2)


def _phase_taps(k: int, s: int) -> tuple[np.ndarray, list[int], int]:
  """One spatial dimension. Returns (taps, starts, d_lo): output q * s + r reads x[q + starts[r]
  + j] for j < m = ceil(k / s) with kernel tap taps[r, j] (k where it reads none: a zero row);
  d_lo = min(starts)."""
  pa = _same_pad_before(k, s)
  m = -(-k // s)
  pairs = [[((r + t - pa) // s, t) for t in range(k) if (r + t - pa) % s == 0] for r in range(s)]
  starts = [min(d for d, _ in p) if p else 0 for p in pairs]
  d_lo = min(starts)
  taps = np.full((s, m), k, np.int32)
  for r, p in enumerate(pairs):
    for d, t in p:
      taps[r, d - starts[r]] = t
  return taps, starts, d_lo


def _tap_shifts(taps: np.ndarray, starts: list[int], k: int) -> tuple[tuple[int, int], ...]:
  """Per kernel tap t < k (one spatial dimension): (its phase r, its offset d) from _phase_taps."""
  out = {}
  for r in range(taps.shape[0]):
    for j, t in enumerate(taps[r]):
      if t < k:   # k: the zero tap
        out[int(t)] = (r, starts[r] + j)
  assert sorted(out) == list(range(k)), out   # every tap in exactly one phase
  return tuple(out[t] for t in range(k))


def _shift(a: jax.Array, d: int, axis: int) -> jax.Array:
  """b[i] = a[i + d] along `axis` (zeros where i + d is out of range); same shape."""
  pads = [(0, 0, 0)] * a.ndim
  pads[axis] = (-d, d, 0)
  return jax.lax.pad(a, jnp.zeros((), a.dtype), pads)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2, 3))
def _col2im(z, shifts_h, shifts_w, stride):
  """Overlap-add of per-tap products z [..., H, W, kh, kw, O] into the phases
  y [..., H, sh, W, sw, O]: y[q, r] = sum of z[q + d, t] over the taps t = (r, d) of phase r.

  Its VJP is written out (_im2col: one concatenation of shifted slices of the cotangent) because
  autodiff's transpose, a sum of kh * kw padded tensors, ran 5-10x slower than the matmul on
  XLA:CPU. No forward-mode (jvp) rule: custom_vjp."""
  sh, sw = stride
  lead, (h, w, kh, kw, o) = z.shape[:-5], z.shape[-5:]
  nl = len(lead)
  acc = [[None] * sw for _ in range(sh)]
  for th, (rh, dh) in enumerate(shifts_h):
    for tw, (rw, dw) in enumerate(shifts_w):
      term = _shift(_shift(z[..., th, tw, :], dh, nl), dw, nl + 1)
      acc[rh][rw] = term if acc[rh][rw] is None else acc[rh][rw] + term
  zero = jnp.zeros(lead + (h, w, o), z.dtype)
  rows = [jnp.stack([zero if a is None else a for a in row], axis=-2) for row in acc]
  return jnp.stack(rows, axis=-4)


def _im2col(g, shifts_h, shifts_w):
  """Transpose of _col2im: g [..., H, sh, W, sw, O] -> [..., H, W, kh, kw, O]."""
  nl = g.ndim - 5
  cols = []
  for rh, dh in shifts_h:
    for rw, dw in shifts_w:
      cols.append(_shift(_shift(g[..., :, rh, :, rw, :], -dh, nl), -dw, nl + 1))
  out = jnp.stack(cols, axis=-2)   # [..., H, W, kh * kw, O]
  return out.reshape(out.shape[:-2] + (len(shifts_h), len(shifts_w), out.shape[-1]))


def _col2im_fwd(z, shifts_h, shifts_w, stride):
  return _col2im(z, shifts_h, shifts_w, stride), None


def _col2im_bwd(shifts_h, shifts_w, stride, _, g):
  return (_im2col(g, shifts_h, shifts_w),)


_col2im.defvjp(_col2im_fwd, _col2im_bwd)


def conv_transpose_col2im(x: jax.Array, kernel: jax.Array, bias: jax.Array | None,
                          stride: tuple[int, int]) -> jax.Array:
  """lax.conv_transpose(x, kernel, stride, "SAME") (+ bias), see conv_transpose_patches: one
  matmul z = x @ kernel[C, kh*kw*O] (exact FLOPs, x itself is the operand: no patches), then the
  phases as sums of shifted slices of z (_col2im, weight-free, elementwise). z is kh*kw*O/C times
  the input (8x for the decoder's C -> C/2 layers, 1.5x for the last, 32 -> 3)."""
  kh, kw, c, o = kernel.shape
  sh, sw = stride
  lead, (h, w) = x.shape[:-3], x.shape[-3:-1]
  (taps_h, start_h, _), (taps_w, start_w, _) = _phase_taps(kh, sh), _phase_taps(kw, sw)
  pa_h, pa_w = _same_pad_before(kh, sh), _same_pad_before(kw, sw)
  # bias folded in as a ones feature of x whose weights are the bias at each phase's tap with
  # offset d = 0 (t = pa - r, which reads no padding), so its gradient comes out of the
  # weight-gradient matmul; when k < s some phase lacks that tap and the bias is added after
  fold = bias is not None and pa_h >= sh - 1 and pa_w >= sw - 1
  wz = kernel.transpose(2, 0, 1, 3).reshape(c, kh * kw * o)     # [C, (kh, kw, O)]
  if fold:
    mask = np.zeros((kh, kw, 1), np.float32)
    mask[pa_h - sh + 1:pa_h + 1, pa_w - sw + 1:pa_w + 1] = 1
    wz = jnp.concatenate([wz, (mask.astype(kernel.dtype) * bias).reshape(1, kh * kw * o)], 0)
    x = jnp.concatenate([x, jnp.ones(x.shape[:-1] + (1,), x.dtype)], axis=-1)
  z = jnp.einsum("...c,ck->...k", x, wz).reshape(lead + (h, w, kh, kw, o))
  y = _col2im(z, _tap_shifts(taps_h, start_h, kh), _tap_shifts(taps_w, start_w, kw), (sh, sw))
  if bias is not None and not fold:
    y = y + bias
  return y.reshape(lead + (h * sh, w * sw, o))


def conv_transpose_phases(x: jax.Array, kernel: jax.Array, bias: jax.Array | None,
                          stride: tuple[int, int]) -> jax.Array:
  """lax.conv_transpose(x, kernel, stride, "SAME") (+ bias), see conv_transpose_patches: each of
  the P = sh*sw phases a VALID conv of the padded x with its m x m sub-kernel (m = ceil(k / s),
  zero rows where a phase has fewer taps), all in one batched matmul [P, ..., m*m*C (+1)] x
  [P, m*m*C (+1), O] (exact FLOPs; patches m*m*P = 16x the input for k=4, s=2), bias as a row of
  the weights (patches carry a constant 1, as in conv2d_patches_bias), then depth-to-space."""
  kh, kw, c, o = kernel.shape
  sh, sw = stride
  lead, (h, w) = x.shape[:-3], x.shape[-3:-1]
  (taps_h, start_h, lo_h), (taps_w, start_w, lo_w) = _phase_taps(kh, sh), _phase_taps(kw, sw)
  mh, mw = taps_h.shape[1], taps_w.shape[1]
  hi_h, hi_w = max(start_h) + mh - 1, max(start_w) + mw - 1   # largest offset d any window reads
  # x_pad[i] = x[i + lo] for the offsets lo..hi around each q (lax.pad: negative pads crop)
  pads = [(0, 0, 0)] * len(lead) + [(-lo_h, hi_h, 0), (-lo_w, hi_w, 0), (0, 0, 0)]
  x_pad = jax.lax.pad(x, jnp.zeros((), x.dtype), pads)
  k0 = jnp.pad(kernel, ((0, 1), (0, 1), (0, 0), (0, 0)))   # tap index k reads zeros
  cols, rows = [], []
  for rh in range(sh):
    for rw in range(sw):
      a, b = start_h[rh] - lo_h, start_w[rw] - lo_w
      xr = x_pad[..., a:a + h + mh - 1, b:b + w + mw - 1, :]
      cols.append(extract_patches(xr, (mh, mw), (1, 1), ones=bias is not None))
      wr = k0[taps_h[rh][:, None], taps_w[rw][None, :]].reshape(mh * mw * c, o)   # [m*m*C, O]
      rows.append(wr if bias is None else jnp.concatenate([wr, bias[None]], axis=0))
  y = jnp.einsum("p...k,pko->p...o", jnp.stack(cols), jnp.stack(rows))   # [P, ..., H, W, O]
  y = y.reshape((sh, sw) + y.shape[1:])
  nl = len(lead)   # [sh, sw, *lead, H, W, O] -> [*lead, H, sh, W, sw, O]
  y = jnp.transpose(y, tuple(range(2, 2 + nl)) + (2 + nl, 0, 3 + nl, 1, 4 + nl))
  return y.reshape(lead + (h * sh, w * sw, o))


TRANSPOSE_FORMS = {"col2im": conv_transpose_col2im, "phases": conv_transpose_phases}


def conv_transpose_patches(x: jax.Array, kernel: jax.Array, bias: jax.Array | None,
                           stride: tuple[int, int], form: str = "col2im") -> jax.Array:
  """lax.conv_transpose(x, kernel, stride, "SAME") (+ bias) for x [..., H, W, C] and kernel
  [kh, kw, C, O] (HWIO, not flipped): [..., H*sh, W*sw, O], by the phase decomposition above.

  form "col2im" (default: fastest on CPU, exact FLOPs, smallest intermediate) or "phases".
  Only slicing, padding and reshapes act on x, so under vmap over per-seed weights the matmul is
  a batched matmul, never a grouped conv."""
  kh, kw, c, o = kernel.shape
  assert x.shape[-1] == c, (x.shape, kernel.shape)
  assert bias is None or bias.shape == (o,), (bias.shape, o)
  if form not in TRANSPOSE_FORMS:
    raise ValueError(f"form must be one of {tuple(TRANSPOSE_FORMS)}, got {form!r}")
  return TRANSPOSE_FORMS[form](x, kernel, bias, tuple(stride))


class PatchConvTranspose(_PatchConvBase):
  """Drop-in for `nn.ConvTranspose(features, kernel_size, strides, padding="SAME")` on NHWC
  inputs (flax's default transpose_kernel=False): same `kernel` [kh, kw, C, O] and `bias` [O].

  form: conv_transpose_patches' "col2im" (default) or "phases"."""
  form: str = "col2im"

  @nn.compact
  def __call__(self, x):
    x, kernel, bias = self._params(x)
    return conv_transpose_patches(x, kernel, bias, tuple(self.strides), self.form)
