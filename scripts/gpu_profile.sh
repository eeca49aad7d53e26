#!/usr/bin/env bash
# One lent-GPU call (<= 10 min): where the agent update's time goes (scripts/profile_agent.py),
# f32 vs bf16, patch vs cuDNN convs, one seed vs 4 vmapped, with device traces summed by region.
# Run with carry [".whl", ".gpu_extra"]; results land in $OUT.
set -u
source scripts/gpu_prelude.sh
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
P="python3 scripts/profile_agent.py --iters 10"
timeout 240 $P --dtypes float32 --conv-impl patches --seeds 0,4 --parts encoder,model,behavior,update \
  --trace --trace-dir /tmp/tr_f32 --out "$OUT/prof_f32_patches.json"
timeout 120 $P --dtypes bfloat16 --conv-impl patches --seeds 0,4 --parts encoder,update \
  --trace --trace-dir /tmp/tr_bf16 --out "$OUT/prof_bf16_patches.json"
timeout 100 $P --dtypes float32,bfloat16 --conv-impl lax --seeds 4 --parts encoder,update --out "$OUT/prof_lax.json"
timeout 60 $P --dtypes float32 --conv-impl patches --seeds 0 --parts update --set scan_unroll=5 --out "$OUT/prof_unroll5.json"
timeout 80 $P --variant dreamer --dtypes float32 --conv-impl patches --seeds 4 --parts model,update --out "$OUT/prof_dreamer.json"
