"""agents/scan_grads.scan: a lax.scan whose Dense weight gradients are taken after the backward
loop. Its values and every gradient must equal lax.scan's (f32 to summation order, also under
vmap; bf16 within its rounding), with a non-Dense parameter and a bool scan input in the step,
and the backward loops must hold fewer matmuls (the point of it)."""
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mjx_infopower.agents import networks, scan_grads

B, T = 5, 7


class Cell(nn.Module):
  dtype: object = jnp.float32

  @nn.compact
  def __call__(self, h, x):
    z = nn.elu(nn.Dense(8, dtype=self.dtype, name="a")(jnp.concatenate([h, x], -1)))
    s = self.param("s", nn.initializers.ones, (8,))            # not a Dense's: JAX's own gradient
    h2 = jnp.tanh(nn.Dense(6, dtype=self.dtype, name="b")(z * s)).astype(jnp.float32)
    out = nn.Dense(6, dtype=self.dtype, use_bias=False, name="c")
    return h2 + 0.1 * (out(h2) + out(2.0 * h2)).astype(jnp.float32)   # one layer, two call sites


def _loss(cell, first):
  def step(params, h, inp):
    x, f = inp
    h = cell.apply(params, jnp.where(f[:, None], 0.0, h), x)
    return h, h.sum(-1)

  def loss(params, h0, xs, hoist):
    c, ys = scan_grads.scan(step, params, h0, (xs, first), unroll=2, hoist=hoist)
    return jnp.sum(c ** 2) + jnp.sum(jnp.sin(ys))
  return loss


def count_dots(jaxpr, keep, inside=False):
  """dot_general equations `eqn` for which keep(eqn, inside) holds, recursively through every
  sub-jaxpr; `inside`: the equation is in a scan body."""
  n = 0
  for eqn in jaxpr.eqns:
    if eqn.primitive.name == "dot_general" and keep(eqn, inside):
      n += 1
    for p in eqn.params.values():
      for sub in (p if isinstance(p, (list, tuple)) else [p]):
        if isinstance(sub, jax.extend.core.ClosedJaxpr):
          n += count_dots(sub.jaxpr, keep, inside or eqn.primitive.name == "scan")
        elif isinstance(sub, jax.extend.core.Jaxpr):
          n += count_dots(sub, keep, inside or eqn.primitive.name == "scan")
  return n


def _dots_in_scans(jaxpr):
  """dot_general equations inside scan bodies, recursively."""
  return count_dots(jaxpr, lambda eqn, inside: inside)


def _inputs(dtype):
  cell = Cell(dtype)
  params = cell.init(jax.random.key(0), jnp.zeros((B, 6)), jnp.zeros((B, 3)))
  params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(jax.random.key(9), p.shape), params)
  xs = jax.random.normal(jax.random.key(1), (T, B, 3))
  first = jax.random.bernoulli(jax.random.key(2), 0.3, (T, B))
  return cell, params, xs, first, jax.random.normal(jax.random.key(3), (B, 6))


def _assert_close(ref, got, tol):
  for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(ref)[0], jax.tree.leaves(got)):
    err = float(jnp.max(jnp.abs(a - b))) / (float(jnp.max(jnp.abs(a))) + 1e-12)
    assert err < tol, (jax.tree_util.keystr(path), err)


def test_scan_grads_equal_lax_scan():
  cell, params, xs, first, h0 = _inputs(jnp.float32)
  loss = _loss(cell, first)
  grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)), static_argnums=3)
  _assert_close(grad(params, h0, xs, False), grad(params, h0, xs, True), 1e-5)
  value = jax.jit(loss, static_argnums=3)
  assert float(value(params, h0, xs, True)) == float(value(params, h0, xs, False))
  # vmapped over 3 seeds' parameters, as the training program runs it
  seeds = jax.vmap(lambda k: cell.init(k, jnp.zeros((B, 6)), jnp.zeros((B, 3))))(
      jax.random.split(jax.random.key(5), 3))
  vgrad = jax.jit(jax.vmap(jax.grad(loss), in_axes=(0, None, None, None)), static_argnums=3)
  _assert_close(vgrad(seeds, h0, xs, False), vgrad(seeds, h0, xs, True), 1e-5)
  # the backward scan holds fewer matmuls: the per-step dW GEMMs of the four call sites are gone
  # from it (they run once, after it)
  count = lambda hoist: _dots_in_scans(jax.make_jaxpr(
      lambda p: jax.grad(loss)(p, h0, xs, hoist))(params).jaxpr)
  assert count(True) < count(False), (count(True), count(False))


class PaddedCell(nn.Module):
  """Only networks.PaddedDense layers (an MLP computed at widths padded to 16, as
  AgentConfig.dense_align runs the actor inside `imagine`)."""
  dtype: object = jnp.float32

  @nn.compact
  def __call__(self, h, x):
    mlp = networks.MLP(6, units=10, layers=2, dtype=self.dtype, align=16)
    out = mlp(jnp.concatenate([h, x], -1))
    return jnp.tanh(out) + 0.5 * h


def test_scan_grads_hoist_padded_dense_layers():
  """A PaddedDense's gradient is taken after the loop too (its X^T G at the padded widths, sliced
  to the logical kernel), equal to lax.scan's; and its per-step dW GEMMs leave the backward scan."""
  cell = PaddedCell()
  params = cell.init(jax.random.key(0), jnp.zeros((B, 6)), jnp.zeros((B, 3)))
  params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(jax.random.key(9), p.shape), params)
  _, _, xs, first, h0 = _inputs(jnp.float32)
  loss = _loss(cell, first)
  grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)), static_argnums=3)
  _assert_close(grad(params, h0, xs, False), grad(params, h0, xs, True), 1e-5)
  count = lambda hoist: _dots_in_scans(jax.make_jaxpr(
      lambda p: jax.grad(loss)(p, h0, xs, hoist))(params).jaxpr)
  assert count(True) < count(False), (count(True), count(False))


def test_scan_grads_equal_lax_scan_in_bfloat16():
  """bf16 compute (the GPU's fast setting): x and g in bf16, dW accumulated in f32."""
  cell, params, xs, first, h0 = _inputs(jnp.bfloat16)
  grad = jax.jit(jax.grad(_loss(cell, first)), static_argnums=3)
  _assert_close(grad(params, h0, xs, False), grad(params, h0, xs, True), 3e-2)


def test_scan_without_hoist_is_lax_scan():
  cell = Cell()
  params = cell.init(jax.random.key(0), jnp.zeros((B, 6)), jnp.zeros((B, 3)))
  xs = jax.random.normal(jax.random.key(1), (T, B, 3))
  step = lambda p, h, x: (cell.apply(p, h, x), h.mean())
  a = scan_grads.scan(step, params, jnp.zeros((B, 6)), xs, hoist=False)
  b = jax.lax.scan(lambda h, x: step(params, h, x), jnp.zeros((B, 6)), xs)
  jax.tree.map(np.testing.assert_array_equal, a, b)
