#!/usr/bin/env bash
# The GPU measurements still owed (BENCHMARKS.md status table), batched for one lent-GPU call of
# at most 10 minutes: `bash scripts/gpu_pending.sh` with carry [".whl", ".gpu_extra", ".gl"].
# Results land in $OUT (JSON per script, rows written as they are measured, and the console in
# $OUT/pending.log), so a call cut by its time limit still returns what it measured. Each step has
# its own limit so one slow step cannot eat the call. Order = value per second of device time; on
# a fresh machine each jitted agent variant costs ~20 s to compile (H200, fourth session), so each
# step asks for few compilations. The learning runs go after this, detached: scripts/gpu_learn.sh.
set -u
source scripts/gpu_prelude.sh
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
exec > >(tee -a "$OUT/pending.log") 2>&1
P="python3 scripts/profile_agent.py --iters 10"
# 1. Agent after the bias fold (agents/conv.py): predicted 4-seed f32 update 60-70 ms on the H100
#    (was 86). Two compilations; the rows are saved before the device trace of the 4-seed update
#    (3 updates, where its time goes) runs on the same compiled function. Then bf16.
timeout 100 $P --dtypes float32 --seeds 0,4 --parts update --trace --trace-dir /tmp/tr --out "$OUT/prof_nwj_f32.json"
timeout 90 $P --dtypes bfloat16 --seeds 0,4 --parts update --out "$OUT/prof_nwj_bf16.json"
# 2. Env rows of issue 2 at 8192 envs, no shadows (renderer without culling on GPU). cartpole
#    physics and render were measured on an H200 in the fourth session; composite and walker not.
timeout 200 python3 scripts/bench_env.py --tasks walker-walk,cartpole-balance_sparse --batch-sizes 8192 \
  --shadows 0 --dm-control-steps 0 --warp-steps 0 --distractor natural --out "$OUT/env.json"
# 3. Dreamer (patch transposed conv) on an H100, to compare with the 646 ms nn.ConvTranspose
#    model gradient measured there (H200, fourth session: 78 ms).
timeout 90 $P --variant dreamer --dtypes float32 --seeds 4 --parts model,update --out "$OUT/prof_dreamer.json"
# 4. Quadruped contact pruning on GPU (helper's prediction: physics 1.2-1.4x, env step 1.1-1.2x).
timeout 100 python3 scripts/quadruped_contacts.py bench --batch 8192 --bench-steps 10 --repeats 3
