"""`lax.scan` whose flax Dense layers get their weight gradients once, after the backward loop.

JAX's transpose of a scan accumulates the cotangent of every closed-over weight inside the
backward loop: for each `nn.Dense` applied in the step, one GEMM x_t^T g_t, one add into the
carried sum, one bias reduction and one add, every step (an 8-seed update's optimised HLO on an
H100, thirty-sixth session: 16 of the ~35 kernels of each backward step of `observe`). Summed over
the steps that is one GEMM over the stacked steps, dW = sum_t x_t^T g_t = X^T G. `scan(...,
hoist=True)` computes it that way:

  * the forward runs the step with every Dense whose kernel is a leaf of `params` intercepted
    (`flax.linen.intercept_methods`): its input x_t is recorded as a scan output and a zero "tap"
    (a scan input) is added to its output, so the backward scan yields g_t = dL/dy_t as the tap's
    cotangent;
  * inside the loop those Dense params are constants (the backward loop computes no weight
    gradient for them); every other leaf of `params` keeps JAX's usual gradient;
  * after the loop dW = X^T G and db = sum G, one GEMM and one reduction per Dense call site.

The result and every gradient equal `jax.lax.scan`'s up to float summation order
(tests/test_scan_grads.py and tests/test_agents.py compare them on fresh random inputs). Used by
`rssm.observe` and `rssm.imagine` when `AgentConfig.hoist_scan_grads`; it pays where the update is
launch-bound (one seed on a GPU). networks.PaddedDense (AgentConfig.dense_align) counts as a Dense.
"""

from __future__ import annotations

import collections
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjx_infopower.agents import networks


def _dense_interceptor(params, on_dense):
  """An intercept_methods hook calling on_dense(key, kernel_index, bias_index, x, y) -> y' for each
  nn.Dense or networks.PaddedDense call whose kernel is a leaf of `params` (found by identity:
  flax hands a module the very arrays of the variables passed to `apply`); key = (kernel_index,
  call number this step). A PaddedDense's x and y are its padded widths: its X^T G is sliced to
  the kernel's shape after the loop (the pad's columns carry no gradient)."""
  index = {id(leaf): i for i, leaf in enumerate(jax.tree.leaves(params))}
  calls = collections.Counter()

  def hook(next_fun, args, kwargs, context):
    mod = context.module
    dense = isinstance(mod, (nn.Dense, networks.PaddedDense))
    if not (dense and context.method_name == "__call__"):
      return next_fun(*args, **kwargs)
    variables = mod.variables.get("params", {})
    k = index.get(id(variables.get("kernel")))
    if k is None:   # a Dense whose params are not `params`' leaves: left as it is
      return next_fun(*args, **kwargs)
    custom_dot = any(getattr(mod, a, None) is not None for a in ("dot_general", "dot_general_cls"))
    if len(args) != 1 or kwargs or custom_dot:   # (PaddedDense has neither attribute)
      raise ValueError(f"scan_grads: Dense {mod.name!r} called in an unsupported form")
    b = index[id(variables["bias"])] if "bias" in variables else None
    key = (k, calls[k])
    calls[k] += 1
    kernel = variables["kernel"]
    x = jnp.asarray(args[0])
    x = x.astype(mod.dtype or jnp.result_type(x, kernel))   # what Dense multiplies (promote_dtype)
    return on_dense(key, k, b, x, next_fun(*args, **kwargs))

  return hook


def scan(step: Callable, params: Any, carry: Any, xs: Any, *, unroll: int = 1,
         hoist: bool = True, name: str | None = None, dw_chunks: int = 1):
  """lax.scan(lambda c, x: step(params, c, x), carry, xs, unroll=unroll); with `hoist`, the
  gradients of the Dense layers whose params are leaves of `params` are taken after the loop,
  each dW = networks.weight_grad(X, G, dw_chunks) (one GEMM, or row blocks' GEMMs summed).
  `name`: the backward pass's ops are named under it (jax.named_call): JAX traces a custom_vjp's
  backward outside the caller's named scopes, by which profile_agent.py attributes kernels."""
  if not hoist:
    return jax.lax.scan(lambda c, x: step(params, c, x), carry, xs, unroll=unroll)
  leaves, treedef = jax.tree.flatten(params)
  dtypes = [jnp.result_type(leaf) for leaf in leaves]
  shapes = [jnp.shape(leaf) for leaf in leaves]
  length = jax.tree.leaves(xs)[0].shape[0]

  # Each Dense call site of one step: its output's shape and dtype and its kernel / bias leaves.
  sites = {}

  def discover(leaves_, carry_, x_):
    def on_dense(key, k, b, x, y):
      sites[key] = (jax.ShapeDtypeStruct(y.shape, y.dtype), k, b)
      return y
    p = jax.tree.unflatten(treedef, leaves_)
    with nn.intercept_methods(_dense_interceptor(p, on_dense)):
      return step(p, carry_, x_)

  spec = lambda a, drop=0: jax.ShapeDtypeStruct(jnp.shape(a)[drop:], jnp.result_type(a))
  jax.eval_shape(discover, jax.tree.map(spec, leaves), jax.tree.map(spec, carry),
                 jax.tree.map(lambda a: spec(a, 1), xs))
  dense = sorted({k for _, k, _ in sites.values()}
                 | {b for _, _, b in sites.values() if b is not None})
  rest = [i for i in range(len(leaves)) if i not in dense]

  def tapped(dense_leaves, rest_leaves, carry_, xs_, taps):
    """The scan with the Dense params as constants, a tap on each Dense output, and each Dense
    input recorded: returns (carry, ys), {site: X [T, ...]}."""
    merged = [None] * len(leaves)
    for i, v in zip(dense, dense_leaves):
      merged[i] = v
    for i, v in zip(rest, rest_leaves):
      merged[i] = v
    p = jax.tree.unflatten(treedef, merged)

    def body(c, inp):
      x_t, tap_t = inp
      inputs = {}

      def on_dense(key, k, b, x, y):
        inputs[key] = x
        return y + tap_t[key].astype(y.dtype)
      with nn.intercept_methods(_dense_interceptor(p, on_dense)):
        c, y = step(p, c, x_t)
      return c, (y, inputs)

    c, (ys, inputs) = jax.lax.scan(body, carry_, (xs_, taps), unroll=unroll)
    return (c, ys), inputs

  @jax.custom_vjp
  def run(leaves_, carry_, xs_):
    p = jax.tree.unflatten(treedef, leaves_)
    return jax.lax.scan(lambda c, x: step(p, c, x), carry_, xs_, unroll=unroll)

  def run_fwd(leaves_, carry_, xs_):
    taps = {key: jnp.zeros((length,) + s.shape, s.dtype) for key, (s, _, _) in sites.items()}
    dense_leaves = [leaves_[i] for i in dense]
    out, vjp_fn, inputs = jax.vjp(
        lambda r, c, x, t: tapped(dense_leaves, r, c, x, t), [leaves_[i] for i in rest],
        carry_, xs_, taps, has_aux=True)
    return out, (vjp_fn, inputs)

  def run_bwd(res, g):
    return (jax.named_call(_bwd, name=name) if name else _bwd)(res, g)

  def _bwd(res, g):
    vjp_fn, inputs = res
    d_rest, d_carry, d_xs, d_taps = vjp_fn(g)
    grads = [None] * len(leaves)
    for i, d in zip(rest, d_rest):
      grads[i] = d
    for key, (_, k, b) in sites.items():
      x, gy = inputs[key], d_taps[key]
      g2 = gy.reshape(-1, gy.shape[-1])
      dw = networks.weight_grad(x, gy, dw_chunks)
      dw = dw[:shapes[k][0], :shapes[k][1]]                # a PaddedDense's logical block
      grads[k] = dw if grads[k] is None else grads[k] + dw
      if b is not None:
        db = jnp.sum(g2.astype(jnp.float32), 0)[:shapes[b][0]]
        grads[b] = db if grads[b] is None else grads[b] + db
    return [g_.astype(dt) for g_, dt in zip(grads, dtypes)], d_carry, d_xs   # every leaf has one

  run.defvjp(run_fwd, run_bwd)
  return run(leaves, carry, xs)
