#!/usr/bin/env bash
# The GPU measurements still owed (BENCHMARKS.md status table), batched for one lent-GPU call of
# at most 10 minutes: `bash scripts/gpu_pending.sh` with carry [".whl", ".gpu_extra", ".gl"].
# Results land in $OUT (JSON per script, rows written as they are measured, and the console in
# $OUT/pending.log), so a call cut by its time limit still returns what it measured. Each step has
# its own limit so one slow step cannot eat the call. Order = value per second of device time; on
# a fresh machine each jitted agent variant costs ~55-60 s to compile on an H100 (~20 s on an
# H200), so each step asks for few compilations. The learning runs go after this, detached: scripts/gpu_learn.sh.
set -u
source scripts/gpu_prelude.sh
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
exec > >(tee -a "$OUT/pending.log") 2>&1
# 1. The whole-frame kernel (kernels/render_fused.py). Sixth session, H100: renderer alone 2.09M
#    frames/s with shadows (6.4x xla), 2.94M without; segmentation equal to the GPU's XLA renderer,
#    but 0.24% of RGB values off by > 1 (the test allows 0.1%). First find which side moved (the
#    XLA renderer on the host CPU is the reference the CPU tests trust), then the kernel tests,
#    then the env rows: prediction walker >= 250k composited frames/s, cartpole >= 1M.
timeout 120 python3 scripts/check_render_impls.py --task walker-walk --frames 4 --out "$OUT/check_walker.json"
timeout 120 python3 scripts/check_render_impls.py --task cartpole-balance --frames 4 --out "$OUT/check_cartpole.json"
JAX_PLATFORMS=cuda timeout 200 python3 -m pytest -q tests/test_kernels.py -p no:cacheprovider --tb=line  # conftest defaults to cpu
timeout 240 python3 scripts/bench_env.py --tasks walker-walk,cartpole-balance_sparse --batch-sizes 8192 \
  --shadows 1 --dm-control-steps 0 --warp-steps 0 --distractor natural --render-impl fused \
  --out "$OUT/env_fused.json"
# 2. The xla rows of the same env run, for comparison on the same machine.
timeout 240 python3 scripts/bench_env.py --tasks walker-walk,cartpole-balance_sparse --batch-sizes 8192 \
  --shadows 1 --dm-control-steps 0 --warp-steps 0 --distractor natural --render-impl xla \
  --out "$OUT/env_xla.json"
# (quadruped_contacts.py bench printed nothing within 150 s at B=8192 (fifth session) nor at
#  B=1024 (sixth): left out until it prints per compile phase on the CPU first.)
