"""The agent learns: the real agent and training program on the point-mass fake
(scripts/learn_check.py; ~30 s a run on 2 cores). A policy that does not steer scores ~0-5 of 50;
after 30 iterations the defaults scored 33-49 (infopower-nwj, seeds 0-3) and 19-31 (dreamer,
seeds 0-1); lambda_max = 10, the setting that did not learn cartpole, scored 1-13
(docs/PERF_NOTES.md)."""
import pytest

from tests import script_module

learn_check = script_module.load("learn_check")


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["infopower-nwj", "dreamer"])
def test_variant_learns_the_point_mass(variant):
  evals = learn_check.run(variant, seed=0, iters=30, overrides={}, log=lambda *a, **k: None)
  assert evals[-1] >= 15.0, evals

