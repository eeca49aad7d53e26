#!/usr/bin/env bash
# The GPU measurements still owed (BENCHMARKS.md status table), batched for one lent-GPU call of
# at most 10 minutes: `bash scripts/gpu_pending.sh` with carry [".whl", ".gpu_extra", ".gl"].
# Results land in $OUT (JSON per script); each step has its own time limit so one slow step
# cannot eat the call. Order = value per second of device time. The learning runs go after this,
# detached: scripts/gpu_learn.sh (they outlive a call while the machine stays warm).
set -u
source scripts/gpu_prelude.sh
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
P="python3 scripts/profile_agent.py --iters 10"
# 1. Agent after the bias fold (agents/conv.py) and the patch transposed conv (dreamer's decoder):
#    predicted 4-seed f32 update 60-70 ms (was 86), dreamer model gradient far below 646 ms.
timeout 150 $P --dtypes float32,bfloat16 --seeds 0,4 --parts encoder,update --trace --trace-dir /tmp/tr --out "$OUT/prof_nwj.json"
timeout 120 $P --variant dreamer --dtypes float32 --seeds 0,4 --parts model,update --out "$OUT/prof_dreamer.json"
# 2. Env rows of issue 2 at 8192 envs (renderer without culling on GPU: cull=None picks off).
timeout 200 python3 scripts/bench_env.py --tasks cartpole-balance_sparse,walker-walk --batch-sizes 8192 \
  --shadows 0 --dm-control-steps 0 --warp-steps 0 --distractor natural --out "$OUT/env.json"
# 3. Quadruped contact pruning on GPU (helper's prediction: physics 1.2-1.4x, env step 1.1-1.2x).
timeout 100 python3 scripts/quadruped_contacts.py bench --batch 8192 --bench-steps 10 --repeats 3
