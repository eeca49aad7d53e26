"""The training program (paper Algorithm 1) as one jitted JAX program vmapped across seeds.

Files read like the pipeline: config.py (TrainConfig, presets) -> replay.py (on-device ring buffer)
-> rollout.py (one episode as a scan) -> program.py (init / iteration / eval, `make_train`) ->
evaluate.py (+ similarity.py) -> sharding.py, memory.py, checkpoint.py -> loop.py (host loop:
logs.py, progress.py, plots.py) -> cli.py, sweeps.py (`mjx-infopower train|sweep`).

`train.make_train(config) -> (init_fn, iteration_fn, eval_fn)` (docs/INTERFACES.md).
"""


def __getattr__(name):
  if name == "make_train":  # lazy: importing a submodule (e.g. train.logs) stays light
    from mjx_infopower.train import program
    return program.make_train
  raise AttributeError(f"module 'mjx_infopower.train' has no attribute {name!r}")
