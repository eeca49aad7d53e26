"""scripts/profile_agent.py's offline kernel count of a compiled program's HLO."""
import jax
import jax.numpy as jnp
import pytest

from tests import script_module

profile_agent = script_module.load("profile_agent")


def _program(outer, inner):
  """A scan of `outer` steps, each an inner scan of `inner` steps, under the named scopes the agent
  uses; the encoder part outside every loop."""
  def f(x):
    with jax.named_scope("imagine"):
      def outer_step(c, _):
        with jax.named_scope("observe"):
          def inner_step(d, _):
            d = jnp.tanh(d @ d.T) * 2.0 + 1.0
            return jnp.sin(d)[::-1], d.sum()
          c, ys = jax.lax.scan(inner_step, c, None, length=inner)
        return jnp.cos(c) @ c, ys.sum()
      c, zs = jax.lax.scan(outer_step, x, None, length=outer)
    with jax.named_scope("encoder"):
      return jnp.exp(c).sum() + zs.sum()
  return jax.jit(f).lower(jnp.ones((4, 4))).compile().as_text()


def test_hlo_kernels_multiplies_each_loop_body_by_its_trip_counts():
  base = profile_agent.hlo_kernels(_program(2, 3))
  assert base.get("encoder", 0) >= 1 and base.get("observe", 0) > 0, base
  # the inner body runs outer x inner times: its region's count scales with the product, the
  # part outside the loops stays
  longer_inner = profile_agent.hlo_kernels(_program(2, 6))
  longer_outer = profile_agent.hlo_kernels(_program(4, 3))
  assert longer_inner["observe"] == 2 * base["observe"], (base, longer_inner)
  assert longer_outer["observe"] == 2 * base["observe"], (base, longer_outer)
  assert longer_inner["encoder"] == longer_outer["encoder"] == base["encoder"]


def test_hlo_kernels_names_text_without_an_entry_computation():
  with pytest.raises(ValueError, match="ENTRY"):
    profile_agent.hlo_kernels("HloModule m\n")


def test_update_flops_counts_every_scan_step_and_every_seed():
  """scripts/bench_agent.py's update_flops: XLA's cost analysis counts a loop body once, so it
  lowers every scan unrolled; each imagined step then adds the same FLOPs, more than the count of
  a rolled scan (its body counted once) adds, and two vmapped seeds cost twice one."""
  import argparse
  from mjx_infopower import agents
  from mjx_infopower.agents import config as agents_config
  bench_agent = script_module.load("bench_agent")
  tiny = {k: v for k, v in agents_config.DEBUG_OVERRIDES.items() if k != "horizon"}
  shape = lambda h: argparse.Namespace(batch=4, length=8, horizon=h, image=64, action_size=6)

  def flops(horizon=5, seeds=0):
    return bench_agent.update_flops("infopower-nwj", shape(horizon), tiny, seeds=seeds)

  def rolled(horizon):   # the same update with its scans left rolled (scan_unroll=1)
    a = shape(horizon)
    agent = agents.make("infopower-nwj", (64, 64, 3), 6, horizon=horizon, scan_unroll=1, **tiny)
    ts = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
    batch = jax.eval_shape(lambda: bench_agent.random_batch(jax.random.PRNGKey(1), 0, a.batch,
                                                            a.length, 64, 6))
    cost = jax.jit(agent.update).lower(ts, batch, jax.random.PRNGKey(2)).cost_analysis()
    return float((cost[0] if isinstance(cost, (list, tuple)) else cost)["flops"])

  f5, f10, f15 = (flops(h) for h in (5, 10, 15))
  assert abs((f15 - f10) - (f10 - f5)) < 0.02 * (f10 - f5), (f5, f10, f15)
  rolled5, rolled10 = rolled(5), rolled(10)
  assert f10 - f5 > 1.5 * (rolled10 - rolled5), (f5, f10, rolled5, rolled10)
  assert abs(flops(seeds=2) - 2 * f5) < 0.005 * f5
