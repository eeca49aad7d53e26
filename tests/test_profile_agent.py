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
