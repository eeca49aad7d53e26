#!/usr/bin/env bash
# The GPU measurements still owed (BENCHMARKS.md status table), in parts that each fit one lent-GPU
# call of at most 10 minutes: `bash scripts/gpu_pending.sh PART` (PART 1 to 4; 5 = the most
# valuable pieces of 1 and 3 in one call, 6 = the rest of 3 after it, 7 = the rest of issue 2
# after 1) with carry [".whl", ".gpu_extra"] (.whl from ../shared/device/wheels.sh, .gpu_extra from
# scripts/make_gpu_extra.sh; quadruped needs the latter). Results land in $OUT (JSON per script,
# rows written as they are measured, and the console in $OUT/pending.log), so a call cut by its time
# limit still returns what it measured. Each step has its own limit so one slow step cannot eat the
# call. Order = value per second of device time. Issue 2's table: batch sizes 1, 64, 1024, 8192 for
# cartpole-balance_sparse, walker-walk, cheetah-run, quadruped-walk; physics, + render, + composite.
set -u
source scripts/gpu_prelude.sh
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
exec > >(tee -a "$OUT/pending.log") 2>&1
B="python3 scripts/bench_env.py --dm-control-steps 0 --warp-steps 0 --distractor natural --render-impl fused --shadows 1"
# steps shared by several parts (argument: the step's time limit in s)
# The 7 kernel tests no GPU call has finished (conftest defaults to cpu), each group under its own
# limit, unbuffered (the twenty-sixth session's `pytest -q` under `timeout` printed nothing: its
# output sat in a pipe buffer when killed): the lowering checks, the walker frames, then the
# all-features model, whose test did not finish in ~220 s on an H100 - first timed apart by
# check_render_impls.py (each impl's lowering and compile printed as they end) to see which side
# is slow. kernel_tests LIMIT K: the tests matching K; kernel_tests_rest LIMIT: the limit of each of
# the two all-features steps.
kernel_tests() { env JAX_PLATFORMS=cuda PYTHONUNBUFFERED=1 timeout "$1" python3 -m pytest -v \
  tests/test_kernels.py -p no:cacheprovider --tb=short --durations=0 -k "$2"; }
kernel_tests_rest() {
  kernel_tests 60 "fused_lowers or auto_impl or fused_env_step"
  kernel_tests 120 "fused_renderer_matches_xla_walker"
  env JAX_PLATFORMS=cuda PYTHONUNBUFFERED=1 timeout "$1" python3 scripts/check_render_impls.py \
    --task all-features --frames 2 --impls xla,fused --out "$OUT/check_all_features.json"
  kernel_tests "$1" "fused_renderer_matches_xla_every_feature"; }
encoder_s8() { timeout "$1" python3 scripts/profile_agent.py --seeds 0,8 --parts encoder --conv-impl patches,s2d,seedloop \
  --out "$OUT/prof_s8_enc.json"; }
update_s8() { timeout "$1" python3 scripts/bench_agent.py --variants infopower-nwj --dtypes float32 --seeds 8 \
  --no-single --conv-impl patches,seedloop --out "$OUT/agent_s8_conv.json"; }
# XLA's while loops as CUDA-graph conditional nodes (no host round trip per scan step)
CMDBUF="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
# One seed, f32, with and without $CMDBUF, same machine. The one-seed update is ~130 sequential
# scan steps (observe 50 + imagine 15, forward and backward), each several small kernels: if launch
# and loop overhead is a large share of its 23.8 ms (scan unroll 5 bought 17%), graphs should cut
# it (prediction: 10-30%).
# The default run also times cuDNN's convs (`lax`) at one seed, where no vmap groups them: the
# encoder was 8.4 of the 24.3 ms with the patch convs (fifth session).
cmdbuf_s1() { local BA="python3 scripts/bench_agent.py --variants infopower-nwj --dtypes float32 --seeds 0 --iters 30"
  timeout "$1" $BA --conv-impl patches,lax --out "$OUT/agent_s1_default.json"
  XLA_FLAGS="${XLA_FLAGS:-} $CMDBUF" timeout "$1" $BA \
    --out "$OUT/agent_s1_cmdbuf_while.json"; }
case "${1:-1}" in
1)
  # What the twenty-fifth and twenty-sixth sessions' part 1 left (measured: cartpole at 8192,
  # 2,471,881 composited, target met; cheetah composited at 8192; walker physics at 1/64/1024;
  # cartpole composited at 64): the 7 kernel tests, walker + render and + composite at 1/64/1024,
  # cartpole composited at 1024
  kernel_tests_rest 90   # 60 + 120 + 90 + 90 s
  timeout 150 $B --tasks walker-walk --batch-sizes 1,64,1024 --modes render,composite --out "$OUT/env_walker_small.json"
  timeout 40 $B --tasks cartpole-balance_sparse --batch-sizes 1024 --modes composite --out "$OUT/env_cartpole_1024.json"
  ;;
2)
  # quadruped (our port; contacts pruned): its GPU compile was never timed, so it goes first with a long limit
  timeout 260 $B --tasks quadruped-walk --batch-sizes 8192 --out "$OUT/env_quadruped.json"
  timeout 150 $B --tasks cheetah-run --batch-sizes 1,64,1024 --out "$OUT/env_cheetah_small.json"
  timeout 100 python3 scripts/check_render_impls.py --task cartpole-balance --frames 4 --out "$OUT/check_cartpole.json"
  ;;
3)
  # The agent at 8 seeds (issue 3): the encoder gradient with the strided vs the space-to-depth
  # patches (prediction: s2d 10-25% faster; if so, make it the default) vs cuDNN's convs looped
  # over seeds (seedloop: 2.7x less memory traffic than patches by XLA's count on CPU, where it is
  # 1.3x slower; prediction on the GPU: faster than both if cuDNN runs these shapes near its
  # usual speed), then a device trace of the whole update by kernel (profile_agent.py also
  # writes the optimised HLO next to the JSON).
  encoder_s8 150
  update_s8 200   # the whole update at 8 seeds with each encoder form (sixth session, f32 patches: 131 ms)
  timeout 200 python3 scripts/profile_agent.py --seeds 8 --parts update --trace --trace-iters 3 \
    --out "$OUT/prof_s8.json"
  # the fastest settings known so far together (bf16 12-20%, unroll 5 17% at one seed)
  timeout 200 python3 scripts/bench_agent.py --variants infopower-nwj --dtypes bfloat16 --seeds 16 \
    --unroll 5 --conv-impl s2d,seedloop --out "$OUT/agent_best.json"
  timeout 200 $B --tasks quadruped-walk --batch-sizes 1,64,1024 --out "$OUT/env_quadruped_small.json"
  ;;
4)
  # Issue 4's throughput (1M env steps <= 30 min for one seed, <= 90 min for 8): the training
  # program's collection and updates timed apart and projected, with the fastest agent settings
  # known (bf16 + scan unroll 5; the fifth session's f32 figure: 4 seeds 7.70 s per iteration)
  timeout 560 python3 scripts/bench_train.py --task walker-walk --variant infopower-nwj --seeds 1 8 \
    --distractor natural --repeats 2 --set 'agent={"compute_dtype": "bfloat16", "scan_unroll": 5}' \
    --out "$OUT/train_bf16_u5.json"
  ;;
5)
  # One call only (a session whose device time allows one): the issue 3 levers to decide on
  # (patches vs seedloop at 8 seeds; CUDA graphs at one seed), in order of value, so a call cut
  # short keeps the first; then the kernels' lowering checks (their GPU frame tests are part 1's)
  update_s8 190
  cmdbuf_s1 120
  kernel_tests 60 "fused_lowers or auto_impl or fused_env_step"
  ;;
6)
  # the rest of 3 after 5: the graphs with bf16 + unroll 5 at one seed and at 8 seeds, the encoder
  # alone at 8 seeds, the trace (in order of value; the call's limit may cut the trace)
  # the fastest one-seed settings known (bf16, scan unroll 5) with and without the graphs
  for cb in "" "$CMDBUF"; do
    XLA_FLAGS="${XLA_FLAGS:-} $cb" timeout 110 python3 scripts/bench_agent.py --variants infopower-nwj \
      --dtypes bfloat16 --seeds 0 --unroll 5 --iters 30 --out "$OUT/agent_s1_bf16_u5${cb:+_cmdbuf}.json"
  done
  encoder_s8 150
  XLA_FLAGS="${XLA_FLAGS:-} $CMDBUF" timeout 150 \
    python3 scripts/bench_agent.py --variants infopower-nwj --dtypes float32 --seeds 8 --no-single \
    --conv-impl patches --out "$OUT/agent_s8_cmdbuf_while.json"
  timeout 200 python3 scripts/profile_agent.py --seeds 8 --parts update --trace --trace-iters 3 \
    --out "$OUT/prof_s8.json"
  ;;
7)
  # the rest of issue 2's GPU table after part 1 (cheetah and quadruped at 1, 64, 1024; quadruped at
  # 8192, whose GPU compile was never timed, first with the longest limit)
  timeout 240 $B --tasks quadruped-walk --batch-sizes 8192 --out "$OUT/env_quadruped.json"
  timeout 140 $B --tasks cheetah-run --batch-sizes 1,64,1024 --out "$OUT/env_cheetah_small.json"
  timeout 170 $B --tasks quadruped-walk --batch-sizes 1,64,1024 --out "$OUT/env_quadruped_small.json"
  ;;
esac
