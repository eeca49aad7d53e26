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
# 1. The fused ray kernel (kernels/raytrace.py, fifth session; lowering to Triton checked on CPU
#    only). Prediction (docs/PERF_NOTES.md): walker renderer alone at B=8192 >= 2x the XLA
#    renderer (514k frames/s without shadows, 335k with, H100), and >= 1.5x on the composited
#    env step. A Triton compile error here is the first thing to fix.
#    Also the CPU's per-primitive loop (make_renderer(loop=True)) on the GPU, for completeness.
timeout 180 python3 scripts/bench_render.py --task walker-walk --batch 8192 --shadows both --cull off \
  --impl both --loop both --out "$OUT/render_impl.json"
timeout 200 python3 scripts/bench_env.py --tasks walker-walk,cartpole-balance_sparse --batch-sizes 8192 \
  --shadows 0 --dm-control-steps 0 --warp-steps 0 --distractor natural --render-impl pallas \
  --out "$OUT/env_pallas.json"
# 2. Agent rows not yet taken with patch convs: 8 and 16 seeds (issue 3's 400 seed-updates/s target).
#    ~60 s compile each on a fresh H100.
timeout 120 python3 scripts/profile_agent.py --iters 10 --dtypes float32 --seeds 8 --parts update --out "$OUT/prof_nwj_s8.json"
timeout 120 python3 scripts/profile_agent.py --iters 10 --dtypes float32 --seeds 16 --parts update --out "$OUT/prof_nwj_s16.json"
# 3. Quadruped contact pruning on GPU (fifth session: printed nothing within 150 s at B=8192; try
#    a smaller batch first).
timeout 100 python3 scripts/quadruped_contacts.py bench --batch 1024 --bench-steps 10 --repeats 3
