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
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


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


class PatchConv(nn.Module):
  """Drop-in for `nn.Conv(features, kernel_size, strides, padding="VALID")` on NHWC inputs.

  fold_bias: add the bias inside the matmul (conv2d_patches_bias) rather than after it."""
  features: int
  kernel_size: tuple[int, int]
  strides: tuple[int, int] = (1, 1)
  dtype: Any = None
  param_dtype: Any = jnp.float32
  kernel_init: Any = nn.initializers.lecun_normal()
  bias_init: Any = nn.initializers.zeros_init()
  fold_bias: bool = True

  @nn.compact
  def __call__(self, x):
    kh, kw = self.kernel_size
    kernel = self.param("kernel", self.kernel_init, (kh, kw, x.shape[-1], self.features), self.param_dtype)
    bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
    dtype = self.dtype or jnp.result_type(x, kernel)
    if self.fold_bias:
      return conv2d_patches_bias(x.astype(dtype), kernel.astype(dtype), bias.astype(dtype),
                                 tuple(self.strides))
    y = conv2d_patches(x.astype(dtype), kernel.astype(dtype), tuple(self.strides))
    return y + bias.astype(dtype)
