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
# 1. The whole-frame kernel (kernels/render_fused.py, sixth session; lowering to Triton checked on
#    CPU only). First the kernel tests on the GPU: there they compile through Triton and compare
#    frames with the XLA renderer on the GPU (a failure here is the first thing to fix). Then the
#    renderer alone, all three impls (H100, sixth session: xla 328k frames/s with shadows, 514k
#    without; the ray kernels 469k / 509k). Prediction (docs/PERF_NOTES.md): fused >= 4x xla on
#    walker at B=8192 (>= 1.3M frames/s with shadows), and the composited env step meets issue 2's
#    targets: walker >= 250k frames/s, cartpole >= 1M.
JAX_PLATFORMS=cuda timeout 200 python3 -m pytest -q -x tests/test_kernels.py -p no:cacheprovider  # conftest defaults to cpu
timeout 150 python3 scripts/bench_render.py --task walker-walk --batch 8192 --shadows both --cull off \
  --impl all --loop off --out "$OUT/render_impl.json"
timeout 240 python3 scripts/bench_env.py --tasks walker-walk,cartpole-balance_sparse --batch-sizes 8192 \
  --shadows 1 --dm-control-steps 0 --warp-steps 0 --distractor natural --render-impl fused \
  --out "$OUT/env_fused.json"
# 2. The xla rows of the same env run, for comparison on the same machine.
timeout 240 python3 scripts/bench_env.py --tasks walker-walk,cartpole-balance_sparse --batch-sizes 8192 \
  --shadows 1 --dm-control-steps 0 --warp-steps 0 --distractor natural --render-impl xla \
  --out "$OUT/env_xla.json"
# (quadruped_contacts.py bench printed nothing within 150 s at B=8192 (fifth session) nor at
#  B=1024 (sixth): left out until it prints per compile phase on the CPU first.)
