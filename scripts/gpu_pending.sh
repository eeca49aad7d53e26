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
# 1. The whole-frame kernel (kernels/render_fused.py), the GPU default since the seventh session
#    (render_impl="auto"). Seventh session, H200: walker composited 284,733 frames/s (xla 155,456);
#    after the TF32 fix every renderer agrees with the host CPU's XLA renderer (seg equal, RGB
#    within 1). Owed: the kernel tests on the GPU, cartpole composited (prediction ~1.4M), and the
#    training program with the kernel (train/return must look like the xla runs').
JAX_PLATFORMS=cuda timeout 250 python3 -m pytest -q tests/test_kernels.py -p no:cacheprovider --tb=line  # conftest defaults to cpu
timeout 200 python3 scripts/bench_env.py --tasks cartpole-balance_sparse --batch-sizes 8192 \
  --shadows 1 --dm-control-steps 0 --warp-steps 0 --distractor natural --render-impl fused \
  --out "$OUT/env_cartpole_fused.json"
timeout 120 python3 scripts/check_render_impls.py --task cartpole-balance --frames 4 --out "$OUT/check_cartpole.json"
# 2. The agent at 8 seeds (issue 3; ninth session, no GPU came): the encoder gradient with the
#    strided vs the space-to-depth patches (prediction: s2d 10-25% faster; if so, make it the
#    default), then a device trace of the whole update by kernel (profile_agent.py also writes the
#    optimised HLO next to the JSON, to read which fusion a kernel is).
timeout 90 python3 scripts/profile_agent.py --seeds 8 --parts encoder --conv-impl patches,s2d \
  --out "$OUT/prof_s8_enc.json"
timeout 170 python3 scripts/profile_agent.py --seeds 8 --parts update --trace --trace-iters 3 \
  --out "$OUT/prof_s8.json"
# (quadruped_contacts.py bench printed nothing within 150 s at B=8192 (fifth session) nor at
#  B=1024 (sixth): left out until it prints per compile phase on the CPU first.)
