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


@pytest.mark.parametrize("impl,in_align", [("patches", 0), ("s2d", 0), ("seedloop", 0),
                                           ("seedloop", 8)])
def test_encoder_impls_share_params_and_agree(impl, in_align):
  obs = jax.random.randint(jax.random.PRNGKey(2), (2, 3, 32, 32, 3), 0, 256).astype(jnp.uint8)
  lax_enc = networks.Encoder((8, 16, 16), conv_impl="lax")
  fast_enc = networks.Encoder((8, 16, 16), conv_impl=impl, in_align=in_align)
  params = lax_enc.init(jax.random.PRNGKey(3), obs)
  np.testing.assert_allclose(fast_enc.apply(params, obs), lax_enc.apply(params, obs), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("hw,c,o", [((31, 31), 4, 6), ((14, 9), 6, 3)])   # odd sides, even
def test_space_to_depth_conv_matches_nn_conv_under_vmap(hw, c, o):
  """The encoder's layer shapes (odd sides drop the row no output reads), per-seed weights under
  vmap: values and gradients (input, kernel, bias) against nn.Conv on fresh random inputs."""
  kx, kp, kb = jax.random.split(jax.random.PRNGKey(hw[0] * 7 + c), 3)
  x = jax.random.normal(kx, (2, 3) + hw + (c,))
  ref = nn.Conv(o, (4, 4), strides=(2, 2), padding="VALID")
  params = jax.vmap(ref.init)(jax.random.split(kp, 2), x)
  params["params"]["bias"] = jax.random.normal(kb, (2, o))
  fast = conv.PatchConv(o, (4, 4), (2, 2), s2d=True)
  np.testing.assert_allclose(jax.vmap(fast.apply)(params, x), jax.vmap(ref.apply)(params, x),
                             rtol=1e-5, atol=1e-5)
  loss = lambda m: lambda p, xi: jnp.sum(jnp.tanh(m.apply(p, xi)) ** 2)
  g_ref = jax.vmap(jax.grad(loss(ref), argnums=(0, 1)))(params, x)
  g_fast = jax.vmap(jax.grad(loss(fast), argnums=(0, 1)))(params, x)
  for a, b in zip(jax.tree.leaves(g_ref), jax.tree.leaves(g_fast)):
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("hw,c,o,stride,transpose,in_align", [
    ((31, 31), 4, 6, (2, 2), False, 0), pytest.param((9, 8), 2, 5, (1, 2), False, 0, marks=pytest.mark.slow),
    ((5, 3), 3, 2, (2, 1), True, 0), ((13, 13), 3, 4, (2, 2), False, 8)])
def test_seedloop_conv_matches_nn_conv_under_nested_vmap(hw, c, o, stride, transpose, in_align):
  """seedloop_conv's vmap rules (a loop over per-seed weights; shared weights folded into the
  batch) and its custom VJP against nn.Conv / nn.ConvTranspose on fresh random inputs: values and
  gradients (input, kernel, bias) under vmap over seeds of vmap over groups sharing their seed's
  weights, and the same without the outer vmap. in_align=8: the input channels 3 padded to 8
  (the encoder's first layer with conv_in_align)."""
  kx, kp, kb, kc = jax.random.split(jax.random.PRNGKey(hw[0] * 11 + c), 4)
  x = jax.random.normal(kx, (2, 3, 2) + hw + (c,))                 # [seeds, groups, N, H, W, C]
  ref = (nn.ConvTranspose(o, (4, 4), strides=stride, padding="SAME") if transpose
         else nn.Conv(o, (4, 4), strides=stride, padding="VALID"))
  params = jax.vmap(ref.init)(jax.random.split(kp, 2), x[:, 0])
  params["params"]["bias"] = jax.random.normal(kb, (2, o))
  fast = conv.SeedLoopConv(o, (4, 4), stride, transpose=transpose, in_align=in_align)
  assert jax.tree.map(jnp.shape, fast.init(kp, x[0, 0])) == jax.tree.map(lambda a: a.shape[1:],
                                                                          params)
  groups = lambda m: jax.vmap(m.apply, (None, 0))                  # one seed, its groups
  cot = jax.random.normal(kc, jax.vmap(groups(ref))(params, x).shape)

  def loss(m):
    return lambda p, xs, cs: jnp.sum(groups(m)(p, xs) * cs + jnp.tanh(groups(m)(p, xs)) ** 2)
  np.testing.assert_allclose(jax.vmap(groups(fast))(params, x), jax.vmap(groups(ref))(params, x),
                             rtol=1e-5, atol=1e-5)
  grad = lambda m: jax.grad(loss(m), argnums=(0, 1))
  one = lambda tree: jax.tree.map(lambda a: a[0], tree)
  for got, want in [(jax.vmap(grad(fast))(params, x, cot), jax.vmap(grad(ref))(params, x, cot)),
                    (grad(fast)(one(params), x[0], cot[0]), grad(ref)(one(params), x[0], cot[0]))]:
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
      np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


def test_seedloop_conv_loops_over_seeds_instead_of_grouping():
  """The point of the form: under vmap over per-seed weights the gradient program has one plain
  convolution per seed and op (forward, input gradient, weight gradient), none grouped."""
  x = jax.random.normal(jax.random.PRNGKey(0), (3, 2, 12, 12, 2))
  fast = conv.SeedLoopConv(4, (4, 4), (2, 2))
  params = jax.vmap(fast.init)(jax.random.split(jax.random.PRNGKey(1), 3), x)
  loss = lambda p, xi: jnp.sum(jnp.tanh(fast.apply(p, xi)) ** 2)
  hlo = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1)))).lower(params, x).compile().as_text()
  convs = [line for line in hlo.splitlines() if " convolution(" in line]
  assert len(convs) == 3 * 3, convs     # the linear ops' unused forward convs are gone
  assert not any("group_count" in line for line in convs), convs


def test_space_to_depth_conv_needs_an_even_kernel():
  with pytest.raises(ValueError, match="even kernel"):
    conv.space_to_depth_conv(jnp.zeros((1, 9, 9, 2)), jnp.zeros((3, 3, 2, 4)), jnp.zeros(4))


def test_kernel_larger_than_input_is_an_error():
  with pytest.raises(ValueError, match="smaller than the kernel"):
    conv.extract_patches(jnp.zeros((1, 3, 3, 1)), (4, 4), (2, 2))


# --- PatchConvTranspose against nn.ConvTranspose (lax.conv_transpose, "SAME") -----------------

@pytest.mark.parametrize("form", ["col2im", "phases"])
@pytest.mark.parametrize("shape,kernel,stride,features", [
    ((2, 4, 4, 16), (4, 4), (2, 2), 8),       # decoder layers, quarter width: 4 -> 8 ...
    ((2, 16, 16, 8), (4, 4), (2, 2), 3),      # ... and the last one, 16 -> 32 pixels, 3 channels
    ((3, 5, 7, 3), (4, 4), (2, 2), 5),        # odd sizes
    ((1, 6, 5, 2), (3, 5), (2, 3), 4),        # k % s != 0: phases with fewer taps (zero rows)
    ((2, 4, 3, 3), (2, 1), (3, 2), 2),        # s > k - 1 (lax's other padding rule), empty phases
    ((1, 5, 5, 2), (3, 3), (1, 1), 3),        # stride 1: a plain SAME conv
])
def test_patch_conv_transpose_matches_nn_conv_transpose(form, shape, kernel, stride, features):
  kx, kp, kn = jax.random.split(jax.random.PRNGKey(sum(shape) + sum(kernel) + sum(stride)), 3)
  x = jax.random.normal(kx, shape)
  ref = nn.ConvTranspose(features, kernel, strides=stride, padding="SAME")
  params = ref.init(kp, x)
  params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(kn, p.shape), params)  # bias != 0
  fast = conv.PatchConvTranspose(features, kernel, strides=stride, form=form)
  assert jax.tree.map(jnp.shape, fast.init(kp, x)) == jax.tree.map(jnp.shape, params)
  want = ref.apply(params, x)
  assert want.shape == shape[:1] + (shape[1] * stride[0], shape[2] * stride[1], features)
  np.testing.assert_allclose(fast.apply(params, x), want, rtol=1e-5, atol=1e-5)


def test_patch_conv_transpose_real_decoder_layers():
  """The full-width 64x64 decoder's layer shapes (channels 256 -> 128 -> 64 -> 32 -> 3) at batch 2."""
  key = jax.random.PRNGKey(7)
  for hw, cin, cout in [(4, 256, 128), (8, 128, 64), (16, 64, 32), (32, 32, 3)]:
    kx, kp, kn, key = jax.random.split(key, 4)
    x = jax.random.normal(kx, (2, hw, hw, cin))
    ref = nn.ConvTranspose(cout, (4, 4), strides=(2, 2), padding="SAME")
    params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(kn, p.shape), ref.init(kp, x))
    np.testing.assert_allclose(conv.PatchConvTranspose(cout, (4, 4), (2, 2)).apply(params, x),
                               ref.apply(params, x), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("form", ["col2im", "phases"])
def test_patch_conv_transpose_gradients_and_vmap_over_weights_match(form):
  """Per-seed weights under vmap, values and gradients (params and input), with a leading batch
  of two axes inside each seed."""
  x = jax.random.normal(jax.random.PRNGKey(0), (3, 2, 2, 6, 5, 4))   # [seeds, N, T, H, W, C]
  ref = nn.ConvTranspose(6, (4, 4), strides=(2, 2), padding="SAME")
  fast = conv.PatchConvTranspose(6, (4, 4), (2, 2), form=form)
  params = jax.vmap(ref.init)(jax.random.split(jax.random.PRNGKey(1), 3), x)
  params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(jax.random.PRNGKey(2), p.shape), params)
  loss = lambda m: lambda p, xi: jnp.sum(jnp.tanh(m.apply(p, xi)) ** 2)
  g_ref = jax.vmap(jax.grad(loss(ref), argnums=(0, 1)))(params, x)
  g_fast = jax.vmap(jax.grad(loss(fast), argnums=(0, 1)))(params, x)
  for a, b in zip(jax.tree.leaves(g_ref), jax.tree.leaves(g_fast)):
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
  # the point of the fast path: no convolution (a grouped one under vmap) in the vmapped gradient
  hlo = jax.jit(jax.vmap(jax.grad(loss(fast)))).lower(params, x).as_text()
  assert "convolution" not in hlo and "dot_general" in hlo


@pytest.mark.parametrize("impl", ["patches", "seedloop"])
def test_decoder_impls_share_params_and_agree(impl):
  feat = jax.random.normal(jax.random.PRNGKey(4), (2, 3, 10))
  lax_dec = networks.Decoder((32, 32), (8, 16, 16), conv_impl="lax")
  fast_dec = networks.Decoder((32, 32), (8, 16, 16), conv_impl=impl)
  params = lax_dec.init(jax.random.PRNGKey(5), feat)
  params = jax.tree.map(lambda p: p + 0.05 * jax.random.normal(jax.random.PRNGKey(6), p.shape), params)
  assert jax.tree.map(jnp.shape, fast_dec.init(jax.random.PRNGKey(5), feat)) == jax.tree.map(
      jnp.shape, params)
  out = fast_dec.apply(params, feat)
  assert out.shape == (2, 3, 32, 32, 3), out.shape
  np.testing.assert_allclose(out, lax_dec.apply(params, feat), rtol=1e-5, atol=1e-5)


def test_patch_conv_transpose_bad_form_is_an_error():
  with pytest.raises(ValueError, match="form must be one of"):
    conv.conv_transpose_patches(jnp.zeros((1, 2, 2, 1)), jnp.zeros((4, 4, 1, 1)), None, (2, 2), "x")


def test_auto_conv_impl_is_seedloop_on_gpu_only(monkeypatch):
  """conv_impl="auto" (the default): the patch matmuls on the CPU; on a GPU the seed-looped library
  convs for the encoder (measured fastest there at one seed and at 8) and the patches for the
  decoder (measured 3.4x faster than its seed loop); an explicit name stays as it is."""
  from mjx_infopower.agents import config as agents_config  # pylint: disable=g-import-not-at-top
  assert agents_config.AgentConfig().conv_impl == "auto"
  monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
  assert agents_config.resolve_conv_impl("auto") == "patches"
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  assert agents_config.resolve_conv_impl("auto") == "seedloop"
  assert agents_config.resolve_conv_impl("auto", "decoder") == "patches"
  for impl in ("patches", "s2d", "seedloop", "lax"):
    assert agents_config.resolve_conv_impl(impl) == impl
    assert agents_config.resolve_conv_impl(impl, "decoder") == impl
  from mjx_infopower.agents import world_model  # pylint: disable=g-import-not-at-top
  nets = world_model.build(agents_config.load("dreamer"), (64, 64, 3), 2)   # as a GPU builds it
  assert (nets.encoder.conv_impl, nets.decoder.conv_impl) == ("seedloop", "patches")
  with pytest.raises(ValueError, match="conv_impl"):
    agents_config.AgentConfig(conv_impl="cudnn")


def test_auto_alignments_are_on_gpu_only(monkeypatch):
  """dense_align and conv_in_align default to AUTO: 64 and (in bfloat16) 8 on a GPU, where they
  measured faster, off on the CPU; an explicit value stays as it is, and the built nets carry it."""
  from mjx_infopower.agents import config as agents_config  # pylint: disable=g-import-not-at-top
  from mjx_infopower.agents import world_model  # pylint: disable=g-import-not-at-top
  cfg = agents_config.AgentConfig()
  assert cfg.dense_align == cfg.conv_in_align == agents_config.AUTO
  monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
  assert agents_config.resolve_dense_align(agents_config.AUTO) == 0
  assert agents_config.resolve_conv_in_align(agents_config.AUTO, "bfloat16") == 0
  nets = world_model.build(cfg, (64, 64, 3), 2)
  assert nets.actor.align == 0 and nets.encoder.in_align == 0
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  assert agents_config.resolve_dense_align(agents_config.AUTO) == 64
  assert agents_config.resolve_conv_in_align(agents_config.AUTO, "bfloat16") == 8
  assert agents_config.resolve_conv_in_align(agents_config.AUTO, "float32") == 0
  for explicit in (0, 16):
    assert agents_config.resolve_dense_align(explicit) == explicit
    assert agents_config.resolve_conv_in_align(explicit, "bfloat16") == explicit
  nets = world_model.build(cfg.replace(compute_dtype="bfloat16"), (64, 64, 3), 2)   # as a GPU builds it
  assert all(m.align == 64 for m in (nets.reward, nets.inverse, nets.actor, nets.value))
  assert nets.encoder.in_align == 8 and nets.encoder.conv_impl == "seedloop"
