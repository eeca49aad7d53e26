"""The patch-matmul conv (agents/conv.py) against flax's nn.Conv, its reference."""
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_infopower.agents import conv
from mjx_infopower.agents import networks


@pytest.mark.parametrize("shape,kernel,stride,features", [
    ((2, 16, 16, 3), (4, 4), (2, 2), 8),
    ((3, 13, 11, 5), (3, 2), (1, 2), 4),
    ((1, 9, 9, 2), (4, 4), (2, 2), 3),
])
def test_patch_conv_matches_nn_conv(shape, kernel, stride, features):
  kx, kp = jax.random.split(jax.random.PRNGKey(sum(shape)))
  x = jax.random.normal(kx, shape)
  ref = nn.Conv(features, kernel, strides=stride, padding="VALID")
  params = ref.init(kp, x)
  params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(kp, p.shape), params)  # non-zero bias
  fast = conv.PatchConv(features, kernel, strides=stride)
  assert jax.tree.map(jnp.shape, fast.init(kp, x)) == jax.tree.map(jnp.shape, params)
  np.testing.assert_allclose(fast.apply(params, x), ref.apply(params, x), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("fold_bias", [True, False])
def test_patch_conv_gradients_and_vmap_over_weights_match(fold_bias):
  """Per-seed weights under vmap (the case the fast path exists for), values and gradients, with
  the bias folded into the matmul (default) or added after it."""
  x = jax.random.normal(jax.random.PRNGKey(0), (3, 2, 20, 20, 3))   # [seeds, N, H, W, C]
  ref = nn.Conv(6, (4, 4), strides=(2, 2), padding="VALID")
  fast = conv.PatchConv(6, (4, 4), (2, 2), fold_bias=fold_bias)
  params = jax.vmap(ref.init)(jax.random.split(jax.random.PRNGKey(1), 3), x)
  loss = lambda m: lambda p, xi: jnp.sum(jnp.tanh(m.apply(p, xi)) ** 2)
  g_ref = jax.vmap(jax.grad(loss(ref)))(params, x)
  g_fast = jax.vmap(jax.grad(loss(fast)))(params, x)
  for a, b in zip(jax.tree.leaves(g_ref), jax.tree.leaves(g_fast)):
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_encoder_impls_share_params_and_agree():
  obs = jax.random.randint(jax.random.PRNGKey(2), (2, 3, 32, 32, 3), 0, 256).astype(jnp.uint8)
  lax_enc = networks.Encoder((8, 16, 16), conv_impl="lax")
  fast_enc = networks.Encoder((8, 16, 16), conv_impl="patches")
  params = lax_enc.init(jax.random.PRNGKey(3), obs)
  np.testing.assert_allclose(fast_enc.apply(params, obs), lax_enc.apply(params, obs), rtol=1e-5, atol=1e-5)


def test_kernel_larger_than_input_is_an_error():
  with pytest.raises(ValueError, match="smaller than the kernel"):
    conv.extract_patches(jnp.zeros((1, 3, 3, 1)), (4, 4), (2, 2))
