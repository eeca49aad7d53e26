#!/usr/bin/env bash
# The GPU measurements still owed (BENCHMARKS.md "status" table), batched for one lent-GPU call of
# at most 10 minutes: `bash scripts/gpu_pending.sh` with carry [".whl", ".gpu_extra", ".gl"].
# Results land in $OUT (JSON per script); each step has its own time limit so one slow step
# cannot eat the call. Order = value per second of device time.
set -u
source scripts/gpu_prelude.sh
for f in .gl/*.deb; do dpkg -x "$f" / ; done; ldconfig
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
# 1. Which renderer settings meet walker's 50% budget (render alone, B=8192).
timeout 90 python3 scripts/bench_render.py --task walker-walk --batch 8192 --shadows both --barriers both --out "$OUT/render.json"
# 2. Env rows of issue 2 at 8192 envs, renderer without shadows (the faster setting).
timeout 200 python3 scripts/bench_env.py --tasks cartpole-balance_sparse,walker-walk --batch-sizes 8192 \
  --shadows 0 --dm-control-steps 0 --warp-steps 0 --distractor natural --out "$OUT/env.json"
# 3. Agent: scanned (as the training program runs it) vs one update per call, 1 and 4 seeds.
timeout 150 python3 scripts/bench_agent.py --variants infopower-nwj --dtypes float32 --seeds 4 --iters 5 --out "$OUT/agent.json"
timeout 120 python3 scripts/bench_agent.py --variants infopower-nwj --dtypes float32 --seeds 0 --inner 100 --iters 1 --out "$OUT/agent_scanned.json"
