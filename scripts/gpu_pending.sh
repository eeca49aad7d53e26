#!/usr/bin/env bash
# The GPU measurements still owed (BENCHMARKS.md status table), in parts that each fit one lent-GPU
# call of at most 10 minutes: `bash scripts/gpu_pending.sh PART` (PART 1 to 3: issue 2's env
# table and kernel tests, issue 3's agent; 4, 5 = issue 4's throughput at 1 and 8 seeds; 6 = the
# one-seed bf16 update's trace, attributed; 7 = the rest of issue 2 after 1; 8 = 4 with 16 episodes
# collected at once per iteration; 9 = 8 at 8 seeds; 10 = the padded MLP widths, dense_align, the padded first
# conv, conv_in_align, and the 8-seed hoisted scan gradients; 11 = the streaming schedule's
# throughput, --collect-steps, at 1 and 8 seeds; 12 = every agent variant's update rate; 13 = 11's
# one seed with --eval-in-stream; 14 = 11's 8 seeds with --eval-in-stream; 15 = that run as a user
# starts it, `mjx-infopower train`, its memory checks and iteration times; 16 = XLA:GPU flags on the
# 8-seed update; 17 = issue 2's cheetah and walker rows after 7 (7 and 17 done, in 19); 18 = 13 and 14 with 62 envs x 8
# ticks per seed; 19 = every row of issue 2's table still owed, 7 and 17 merged, resumable; 20 =
# trim_last_reward off and on at 1 and 8 seeds; 21 = the 8-seed bf16 update's parts and trace as it is
# now; 22 = AgentConfig.dw_chunks, the GEMMs alone then the update) with
# carry [".whl", ".gpu_extra"] (size: scripts/carry_size.sh; .whl from ../shared/device/wheels.sh, .gpu_extra from
# scripts/make_gpu_extra.sh; quadruped needs the latter). Results land in $OUT (JSON per script,
# rows written as they are measured, and the console in $OUT/pending.log), so a call cut by its
# time limit still returns what it measured. Each step has its own limit so one slow step cannot
# eat the call. Order = value per second of device time. Issue 2's table: batch sizes 1, 64,
# 1024, 8192 for cartpole-balance_sparse, walker-walk, cheetah-run, quadruped-walk; physics,
# + render, + composite.
set -u
source scripts/gpu_prelude.sh
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
exec > >(tee -a "$OUT/pending.log") 2>&1
# The fastest agent settings measured (one seed 118.1 updates/s, 8 seeds 176.9 seed-updates/s,
# H200, thirty-ninth session; the alignments are GPU defaults). Learning figures are all float32.
FAST='agent={"compute_dtype": "bfloat16", "scan_unroll": 15, "hoist_scan_grads": true}'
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
  env PYTHONUNBUFFERED=1 timeout "$1" python3 scripts/check_render_impls.py \
    --task all-features --frames 2 --impls xla,fused-rolled,fused --out "$OUT/check_all_features.json"
  kernel_tests "$1" "fused_renderer_matches_xla_every_feature"; }
encoder_s8() { timeout "$1" python3 scripts/profile_agent.py --seeds 0,8 --parts encoder --conv-impl patches,s2d,seedloop \
  --out "$OUT/prof_s8_enc.json"; }
# walker_train LIMIT SEEDS REPEATS OUT [--set KEY=VALUE ...]: issue 4's training-program throughput
# (bench_train.py) on walker-walk, infopower-nwj, natural distractors, in $FAST, to $OUT/OUT.
# Since the forty-ninth session with --compile-ahead: every program compiles at once in threads
# (the 8-seed call of part 14 spent ~130 s compiling updates and collection one after the other,
# then ran out of time in the three eval programs' compiles)
walker_train() { local limit=$1 seeds=$2 repeats=$3 out=$4; shift 4
  timeout "$limit" python3 scripts/bench_train.py --task walker-walk --variant infopower-nwj --seeds "$seeds" \
    --distractor natural --repeats "$repeats" --compile-ahead "$@" --set "$FAST" --out "$OUT/$out"; }
# step NAME LIMIT CMD...: CMD under `timeout`, its limit cut to what DEADLINE (epoch seconds, if
# set) leaves; skipped when under 60 s are left, or when NAME finished (exit 0) in an earlier call
# on this warm machine ($DONE), so a part cut by one call's limit goes on in the next
DONE=${DONE:-/tmp/pending_done}; mkdir -p "$DONE"
step() { local name=$1 limit=$2 left; shift 2
  if [ -e "$DONE/$name" ]; then echo "== $name: finished in an earlier call"; return 0; fi
  if [ -n "${DEADLINE:-}" ]; then
    left=$((DEADLINE - $(date +%s)))
    if [ "$left" -lt 60 ]; then echo "== $name: skipped, ${left}s left"; return 0; fi
    [ "$left" -lt "$limit" ] && limit=$left
  fi
  echo "== $name (limit ${limit}s) $(date -u +%H:%M:%S)"
  timeout "$limit" "$@" && touch "$DONE/$name"; }
case "${1:-1}" in
1)
  # What the twenty-fifth to twenty-seventh sessions' part 1 left (measured: cartpole at 8192,
  # 2,471,881 composited, target met; cheetah composited at 8192; walker physics at 1/64/1024;
  # cartpole composited at 64; walker + render at 1 and 64, H200, compile ~30 s a row): the
  # 7 kernel tests (the all-features frame test did not finish in 90 s on an H200 either), walker
  # + render at 1024 and + composite at 1/64/1024, cartpole composited at 1024 (cut at 40 s)
  # the all-features test model has 37 primitives: since the forty-second session its fused kernel
  # is rolled by default (prediction: the frame test now finishes, in < 90 s)
  kernel_tests_rest 90   # 60 + 120 + 90 + 90 s
  timeout 80 $B --tasks walker-walk --batch-sizes 1024 --modes render --out "$OUT/env_walker_render_1024.json"
  timeout 200 $B --tasks walker-walk --batch-sizes 1,64,1024 --modes composite --out "$OUT/env_walker_composite.json"
  timeout 90 $B --tasks cartpole-balance_sparse --batch-sizes 1024 --modes composite --out "$OUT/env_cartpole_1024.json"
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
  # (the whole update at 8 seeds, patches vs seedloop: measured in the twenty-seventh session)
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
  # known ($FAST). One seed alone: the thirtieth session's call with seeds 1 and 8
  # under a 290 s limit returned nothing (bench_train now prints each phase as it ends).
  # Prediction (H200): updates 100 x 8.5 ms = 0.85 s, collection 500 agent steps x 12 ms = 6 s
  # (walker's physics latency, the thirty-sixth session's B=1 row), so ~7 s per iteration and
  # ~115 min per 1M env steps: the 30 min target missed, collection ~85% of the time.
  walker_train 560 1 2 train_fast_s1.json
  ;;
5)
  # 4 at 8 seeds. Prediction (H200): updates 100 x 45 ms = 4.5 s, collection ~6 s (B=8 is as
  # latency-bound as B=4), ~10.5 s per iteration, ~175 min per 1M for the 8 seeds together: the
  # 90 min target missed (9 is the K = 16 schedule).
  walker_train 560 8 2 train_fast_s8.json
  ;;
6)
  # The one-seed update (issue 3's 100 updates/s target: 83.7 at best, bf16 + unroll 15, H100).
  # The 8-seed bf16 trace (thirty-sixth session, this part then: 67.84 ms, both time predictions
  # held) counted ~5,600 kernels per update, 3,343 of them in `observe`'s scan (~1.9 us each) and
  # 1,395 in `imagine`'s; at one seed the work shrinks 8x and the count stays, so the launches
  # should dominate.
  # (AgentConfig.hoist_scan_grads, off and on, was this part's first step until the
  # thirty-seventh session measured it at one seed: +11.9%, H200; its 8-seed row is in 10.)
  # The one-seed update timed with XLA's defaults (command buffers on) and traced with them
  # off so each kernel keeps its scope (that inflates launch-bound parts). Prediction: bf16
  # unroll 1 with defaults 15-17 ms (the thirtieth session's 62.1 updates/s); traced, observe +
  # imagine >= 50% of the busy time and >= 4,500 of the kernels.
  timeout 120 python3 scripts/profile_agent.py --dtypes bfloat16 --seeds 0 --parts update \
    --conv-impl seedloop --out "$OUT/prof_s1_bf16.json"
  XLA_FLAGS="$(echo ${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=)" timeout 180 \
    python3 scripts/profile_agent.py --dtypes bfloat16 --seeds 0 --parts update --trace --trace-iters 5 \
    --conv-impl seedloop --out "$OUT/prof_s1_bf16_nocmdbuf.json"
  ;;
7|17)
  # issue 2's quadruped (7) and cheetah / walker (17) rows: all measured by part 19 (H200,
  # forty-ninth session), which holds their steps; their predictions and results are in
  # docs/PERF_NOTES.md (forty-eighth and forty-ninth sessions)
  echo "part $1: done, folded into part 19"
  ;;

8)
  # 4 with K = 16 walker episodes collected in parallel per iteration and 16x the updates, so the
  # paper's ratio (100 updates per 1,000 env steps) holds but the policy changes every 16 episodes
  # instead of every one. At one seed the collection is latency-bound (B=4 runs at B=1's 11.5 ms
  # per agent step), so K episodes cost about one. Prediction (H200, $FAST: 8.5 ms per update):
  # updates 1,600 x 8.5 ms = 13.6 s, collection ~6.5 s, ~20 s per 16,000 env steps, ~21 min per
  # 1M (H100 ~25): the 30 min target met at one seed, update-bound.
  # Learning: on the CPU state-image check 4 episodes per iteration (4x the updates) scored 225
  # against the default's 189 (5 seeds, thirtieth session), so the schedule is not ruled out.
  # Measured (H200, forty-first session, --repeats 1 under a 370 s limit): updates 15.05 s,
  # collection 6.25 s (22.1 min per 1M without evaluation); the call ended while the eval program
  # compiled, so its time (predicted 5-7 s per one-episode evaluation) is what this part still owes.
  walker_train 560 1 2 train_fast_s1_k16.json --set envs_per_seed=16 --set updates_per_iter=1600
  ;;
9)
  # 8 at 8 seeds: issue 4's 8-seed target (<= 90 min per 1M env steps each). Prediction (H200,
  # the thirty-ninth session's 45.2 ms per 8-seed update): updates 1,600 x 45 ms = 72 s,
  # collection 500 agent steps x ~15 ms = 7.5 s (B = 128, latency-bound like B = 64's 13.0 ms),
  # ~80 s per 16,000 env steps a seed, so 62.5 iterations = 75-95 min per 1M: the target met or
  # missed narrowly; updates ~90% of the time. (H100: ~1.2x the update time.)
  walker_train 580 8 1 train_fast_s8_k16.json --set envs_per_seed=16 --set updates_per_iter=1600
  ;;
10)
  # After the thirty-seventh session's call (H200): the hoisted scan gradients took one seed's bf16 update
  # from 11.42 to 10.20 ms (87.6 -> 98.0 updates/s); the 8-seed hoisted row was cut. bf16 GEMMs
  # of width 300 ran at ~120 TFLOP/s against 486 at 320 (x @ w, M = 300,000): rows of 300 bf16
  # are not 16-byte aligned. AgentConfig.dense_align pads the MLPs' widths (the same network;
  # since the thirty-eighth session scan_grads hoists the actor's padded layers in `imagine` too).
  # AgentConfig.conv_in_align pads the encoder's first conv's 3 input channels to 8: the 8-seed
  # trace (H100, thirty-sixth session) ran that conv's forward with cuDNN's generic engine,
  # 0.48 ms a seed (~15 TFLOP/s).
  # Predictions (either card): dense_align=64 + hoist: one seed 5-15% faster than hoist alone,
  # 8 seeds 15-30% faster; + conv_in_align=8: a further 2-5% at one seed and 3-6% at 8; hoist at
  # 8 seeds within +-3% of plain; width 304 within 15% of 320's TFLOP/s (alignment, not tiles).
  # Since the thirty-ninth session the lambda-returns are one matmul and the clip's norm one
  # reduction (-163 launches of one seed's 1,980 by scripts/hlo_offline.py); the first step times
  # the code before that (.gpu_base/: `git archive` of the commit before, carried) in the same
  # call. Prediction: the new code's one-seed hoisted row 1.5-3% faster than .gpu_base's (about
  # 1.6 us a launch, as the hoist's -782 launches bought -1.22 ms); at 8 seeds within 1%.
  # Measured in the thirty-ninth session (H200; BENCHMARKS.md): both alignments are GPU defaults
  # (AUTO) since, so the rows below name every alignment explicitly.
  A="python3 scripts/bench_agent.py --variants infopower-nwj --dtypes bfloat16 --seeds 8 --unroll 15 --iters 30 --no-flops --conv-in-align 0"
  [ -d .gpu_base ] && env PYTHONPATH="$PWD/.gpu_base:$PYTHONPATH" timeout 110 python3 .gpu_base/scripts/bench_agent.py --variants infopower-nwj \
    --dtypes bfloat16 --seeds 0 --unroll 15 --iters 30 --no-flops --hoist 1 --out "$OUT/agent_bf16_u15_h1_base.json"
  timeout 230 $A --hoist 1 --align 0,64 --out "$OUT/agent_bf16_u15_h1_align.json"
  timeout 130 $A --hoist 1 --align 64 --conv-in-align 8 --out "$OUT/agent_bf16_u15_h1_a64_c8.json"
  timeout 130 $A --no-single --hoist 0 --align 0,64 --out "$OUT/agent_bf16_u15_h0_align.json"
  timeout 40 python3 scripts/bench_matmul.py --dtypes bfloat16 --out "$OUT/matmul.json"
  ;;
11)
  # The streaming schedule (forty-third session, --collect-steps): 16 walker envs per seed run on
  # across iterations, 31 ticks each, then the paper's 100 updates: its ratio and its policy
  # refresh (every ~990 env steps), with 31 sequential agent steps of collection per iteration
  # instead of 500. Prediction (H100, the forty-second session's times): one seed 100 x 10.1 ms
  # updates + ~0.4 s collection (B = 16, latency-bound at ~12 ms an agent step) = ~1.4 s per
  # iteration, 1,008 iterations = ~24 min, + 101 evaluations x 5.5 s = ~33 min per 1M: the
  # one-seed target missed by ~10%, by the evaluations (every 10k steps: 101, where the
  # 16-episode schedule's 16k iterations gave 63). 8 seeds: 100 x 51.9 ms + ~0.45 s = ~5.6 s,
  # ~95 min + 101 x 6.4 s = ~105 min.
  walker_train 280 1 3 train_stream_s1.json --set envs_per_seed=16 --set collect_steps=31
  walker_train 290 8 2 train_stream_s8.json --set envs_per_seed=16 --set collect_steps=31
  ;;
13)
  # 11's one-seed row with the evaluations in the stream (forty-fifth session, --eval-in-stream:
  # train/stream_eval.py), beside the row without, on the same machine. Prediction (H100): the
  # collect program with 2 more envs (2 groups x 1 episode) in its vmapped step, +0-5% (the tick is
  # launch-bound); each evaluation costs its start (one reset) and finish (latents of 501 frames
  # + sim), ~0.1-0.3 s together, against ~5.5 s for the program of its own; one drain of ~6 s at
  # the end: 1M in ~24-25 min instead of ~33, the one-seed target met. The forty-fifth session's
  # try (H200, the last 225 s of its device time) timed the updates (first call 53.9 s, then
  # 0.973 s per 100) and was cut in the collect program's first call, >150 s in: this part gets a
  # call of its own; part 11's first row, on the same warm machine, is its baseline.
  # Measured (H100, forty-sixth session, 486 s): 25.6 min per 1M (updates 1.029 s, collection
  # 0.490 s, 0.028 s per evaluation, one 6.45 s drain); part 11's row without: collection 0.491 s.
  walker_train 560 1 2 train_stream_s1_evalin.json --set envs_per_seed=16 --set collect_steps=31 \
    --set eval_in_stream=true
  ;;
14)
  # Done (H200, fifty-second session, every phase timed; BENCHMARKS.md "Fifty-second session"
  # under "Training program"): updates 4.463 s + collection 0.449 s per iteration, 102
  # evaluations x 0.015 s, one 6.70 s drain = 82.3 min per 1M for the 8 seeds (prediction ~86:
  # value_once and the trim made the updates faster than counted).
  # Measured (H200, forty-ninth session, 372 s limit): updates 4.720 s + collection 0.478 s =
  # 86.9 min per 1M without the evaluations' start/finish/drain, whose three programs were still
  # compiling at the limit. Prediction with --compile-ahead (H200 or H100): the eval programs'
  # start + finish ~0.03-0.1 s, the drain ~7 s, the projection +0.1-0.3 min (H200 ~87.1).
  # 11's 8-seed row with the evaluations in the stream: the 8-seed projection with its
  # evaluations (part 11's 8-seed row measured 97.0 min per 1M without them on an H100, forty-sixth
  # session: updates 5.273 s, collection 0.526 s per iteration; its eval-program step was cut in
  # that program's compile). Prediction: on an H100 97.0 + ~0.2 min (collection +0-3% with 16 eval
  # envs beside the 128; one ~6.5 s drain): the 90 min target missed; on an H200 (its 8-seed update
  # 45.2 ms in bench_agent, thirty-ninth session, ~47 ms inside the program) ~88 min, met.
  walker_train 560 8 2 train_stream_s8_evalin.json --set envs_per_seed=16 --set collect_steps=31 \
    --set eval_in_stream=true
  ;;
15)
  # 14's run as `mjx-infopower train` starts it (bench_train.py skips the memory checks): 8 seeds,
  # 1M env steps, the replay the whole run (501,008 frames a seed: 5.75 GiB, 46 GiB for the 8).
  # The pre-compile estimate (CPU-side, with the GPU's seedloop convs) is ~51 GiB a device; XLA's
  # buffer assignment of the 8-seed bf16 update compiled offline for an H100
  # (scripts/hlo_offline.py, forty-sixth session) has 11.05 GiB of temporaries, so the compiled
  # check counts ~58 GiB against 90% of the H100's 59.4 GiB (JAX's default preallocation, 0.75).
  # Prediction: at the default fraction it refuses once compiled, naming 7 seeds and
  # XLA_PYTHON_CLIENT_MEM_FRACTION; at 0.9 (71.3 GiB) it starts, the start-up line names each
  # program's GiB, and iterations take ~5.9 s (part 11: 5.80 s + the groups' start / finish).
  # SIGKILL: no checkpoint on exit (46 GiB of replay on a 64 GiB disk).
  S8="python3 -m mjx_infopower.cli train --task walker-walk --variant infopower-nwj --distractor natural --seeds 8
    --env-steps 1000000 --envs-per-seed 16 --collect-steps 31 --eval-in-stream --agent compute_dtype=bfloat16
    --agent scan_unroll=15 --agent hoist_scan_grads=true --checkpoint-every 1000000"
  timeout -s KILL 290 $S8 --logdir /tmp/s8_default
  env XLA_PYTHON_CLIENT_MEM_FRACTION=0.9 timeout -s KILL 290 $S8 --logdir /tmp/s8_frac90
  cp /tmp/s8_frac90/metrics.jsonl "$OUT/train_cli_s8_metrics.jsonl" 2>/dev/null
  ;;
16)
  # Done (H200, fifty-second session): default 43.36 ms, +WHILE,+CONDITIONAL 43.36, Triton GEMMs
  # off 43.86, cuBLASLt 43.38: no flag helps; the default stays.
  # XLA:GPU's own flags on the 8-seed bf16 update (issue 4's 8-seed target: 97.0 min per 1M on an
  # H100, 52.7 ms per 8-seed update inside the program; 90 min needs <= 48.5 ms). No session has
  # tried XLA flags but command buffers off (for traces). One process per flag set (XLA_FLAGS is
  # read once); an unknown flag in this jaxlib fails its row at once. Rows: the default; the
  # scans' while loops and conditionals recorded into the command buffers (CUDA graphs) too;
  # cuBLAS for every GEMM instead of Triton's; cuBLASLt (4 x 140 s: the 8-seed update compiled in
  # ~89 s in bench_train on an H100).
  # Predictions (H100): default ~52 ms; +WHILE,+CONDITIONAL -0-8% (the update's ~5,600 launches,
  # ~1-2 us each, are no longer most of the time at 8 seeds, thirty-sixth session's trace);
  # Triton off +-10% (sign unknown: its GEMMs are 300-320 wide, 2,500-40,000 rows); cuBLASLt
  # within +-3%. Offline (scripts/hlo_offline.py, the CUDA plugin of jax 0.10.2, H100 target, this
  # update): the four flag sets all parse; the default's 406 GEMMs are Triton fusions (a real H100's
  # autotuner kept ~93% so, thirty-ninth session), Triton off makes them cuBLASLt calls with 120
  # more launches (1,969 -> 2,089: epilogues no longer fused), the other two leave the HLO as it
  # is (command buffers are formed after it). A row under 48.5 ms is then checked inside the program
  # (bench_train, part 14 with the flags) before it becomes a default.
  A8="python3 scripts/bench_agent.py --variants infopower-nwj --dtypes bfloat16 --seeds 8 --no-single --unroll 15 --hoist 1 --iters 20 --no-flops"
  for f in "" "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" "--xla_gpu_enable_triton_gemm=false" \
      "--xla_gpu_enable_cublaslt=true"; do
    n=$(echo "${f:-default}" | tr -c 'a-zA-Z0-9_\n' '_' | sed 's/^__//')
    echo "== XLA_FLAGS='$f'"
    env XLA_FLAGS="$f" timeout 140 $A8 --out "$OUT/agent_s8_flags_$n.json"
  done
  ;;
18)
  # 14 with more envs per seed and fewer ticks, the same 496 agent steps (992 env steps) and 100
  # updates per iteration: 62 envs x 8 ticks (part 11's 16 x 31: 8 seeds 5.273 s of updates +
  # 0.526 s of collection per iteration on an H100, 97.0 min per 1M; one seed 1.029 + 0.490 s).
  # A walker tick is latency-bound (~12 ms at B=1, 14.5 ms of physics at B=1024), so collection
  # should shrink with the ticks. The paper's ratio and policy refresh hold; what changes is that
  # each env's episodes span 63 iterations instead of 16, and 7 in-stream evaluation groups
  # overlap instead of 2. 62 is about the most envs the prefill allows: its 7 episodes leave
  # ceil(7 x 501 / K) frames per env, >= seq_len 50 needs K <= 71 (124 x 4 would leave 29).
  # Prediction (H100): collection 0.15-0.2 s at 8 seeds and ~0.12 s at one seed; with the
  # updates unchanged, 8 seeds 91-92 min per 1M (alone not enough for 90: the update needs to be
  # under ~50 ms too, part 16) and one seed ~19 min.
  walker_train 300 8 2 train_stream62x8_s8_evalin.json --set envs_per_seed=62 --set collect_steps=8 \
    --set eval_in_stream=true
  walker_train 250 1 2 train_stream62x8_s1_evalin.json --set envs_per_seed=62 --set collect_steps=8 \
    --set eval_in_stream=true
  ;;
12)
  # Issue 3 item 7's table, the rows still owed. Measured (H100, fiftieth session; BENCHMARKS.md,
  # "Fiftieth session" under "Agent"): every variant in bf16 (unroll 15 + hoist + value_once + the
  # GPU's alignments) at one seed without vmap and at 8 seeds; infopower-nwj at 4 and 16 seeds.
  # H200, fifty-second session (+ trim_last_reward): bf16 at 1 vmapped for all seven, at 4 seeds
  # for the six others, at 16 seeds for infopower-nce, -nopolicy, dreamer and c-dreamer (the step
  # was cut there by the device time; its rows are in docs/results/h200_s52_agent_variants_*).
  # Owed: bf16 at 16 seeds for nongenerative-dreamer and inverse-only; float32 (the same settings
  # otherwise) at one seed, 1, 4, 8 and 16 for all seven. Run as
  # `DEADLINE=$(($(date +%s) + 580)) bash scripts/gpu_pending.sh 12` on a warm machine, again in
  # the next call: finished steps are skipped (part 19's pattern). ~25-55 s of compile a row, 4 at
  # once (--compile-workers 4, ~2x overlap on the 16-core host).
  # Predictions (H100, from this session's bf16 rows): bf16 at 16 seeds +5-9% over 8 for every
  # variant (nwj +6.8%), dreamer 16 seeds may not fit in 80 GB (its 8-seed update 103 ms; it
  # refuses or falls to ~80 seed-updates/s); float32 0.55-0.7x of bf16 (thirty-ninth session, H200:
  # one seed 61.3 against 116.3, 8 seeds 103.5 against 171.9).
  V=infopower-nwj,infopower-nce,infopower-nwj-nopolicy,dreamer,c-dreamer,nongenerative-dreamer,inverse-only
  A="python3 scripts/bench_agent.py --unroll 15 --hoist 1 --no-flops --compile-workers 4"
  step v_bf16_16b 200 $A --variants nongenerative-dreamer,inverse-only --dtypes bfloat16 --seeds 16 \
    --no-single --iters 10 --out "$OUT/agent_variants_bf16_s16b.json"
  step v_f32_single 260 $A --variants $V --dtypes float32 --seeds 0 --iters 30 \
    --out "$OUT/agent_variants_f32_single.json"
  step v_f32_1_4 300 $A --variants $V --dtypes float32 --seeds 1,4 --no-single --iters 10 \
    --out "$OUT/agent_variants_f32_s1_4.json"
  step v_f32_8 260 $A --variants $V --dtypes float32 --seeds 8 --no-single --iters 10 \
    --out "$OUT/agent_variants_f32_s8.json"
  step v_f32_16 300 $A --variants $V --dtypes float32 --seeds 16 --no-single --iters 5 \
    --out "$OUT/agent_variants_f32_s16.json"
  ;;
20)
  # Done (H200, fifty-second session): 8 seeds 43.69 -> 43.29 ms (-0.9%), one seed 8.322 ->
  # 8.311 ms (noise).
  # trim_last_reward (fifty-first session, the default since): the imagined reward head and
  # bonus on states 1..H-1 only. Counted on the CPU (bf16, the GPU's widths): 572.2 -> 565.2 GFLOP
  # per seed (-1.23%). Prediction (H100, bf16, unroll 15, hoist, value_once): 8 seeds 49.3 ->
  # ~48.7 ms (-0.6 ms; the 90-min 8-seed figure needs <= 48.5 inside the program), one seed
  # -0.05-0.15 ms (launch-bound: the heads' last row adds no launches, so maybe nothing). ~150 s.
  A="python3 scripts/bench_agent.py --variants infopower-nwj --dtypes bfloat16 --unroll 15 --hoist 1 --trim 0,1 --no-flops --compile-workers 2"
  timeout 200 $A --seeds 8 --no-single --iters 20 --out "$OUT/agent_trim_s8.json"
  timeout 150 $A --seeds 0 --iters 50 --out "$OUT/agent_trim_single.json"
  ;;
22)
  # AgentConfig.dw_chunks (fifty-second session, off by default): each weight gradient X^T G of
  # the padded MLP layers and the hoisted scans as row blocks' batched GEMM, summed (split-K by
  # hand). Why: bench_matmul on an H200 (thirty-seventh session), 300,000 rows, bf16, width 320:
  # x @ w 486 TFLOP/s but x.T @ g 162: the 320 x 320 output is ~9 tiles for a 300k-long
  # reduction. The 8-seed update's heads, actor and value (16 such dWs a seed, ~123 GFLOP a seed,
  # ~1 TFLOP at 8 seeds) would take ~6 ms at 162 TFLOP/s. First the GEMMs alone (one GEMM of
  # 300k rows, and 8 seeds x 37,500 vmapped as the update has them), then the 8-seed and
  # one-seed update. XLA splits K by itself: the H100 target compiled here without autotuning
  # (scripts/hlo_offline.py's on_h100) turns the one 8 x 37,500-row dW into an f32[8,2,320,320]
  # GEMM plus a reduce; dw_chunks 16 gives f32[120,320,320] (15 blocks a seed), not split
  # again. On the card the autotuner picks its split; this measures whether ours beats it.
  # Predictions (H200): dw at 8 seeds x 37,500, one GEMM 150-250 TFLOP/s, best
  # of 4-32 blocks >= 350; if so the 8-seed update 43.3 -> 40-42 ms at the best block count, one
  # seed 8.3 -> 7.9-8.3 (its dWs have 9 tiles each: the split helps more per GEMM, but ~0.8 ms
  # of them in all). ~250 s.
  timeout 80 python3 scripts/bench_matmul.py --widths 320 --dtypes bfloat16 --seeds 1,8 \
    --dw-chunks 1,4,8,16,32 --out "$OUT/matmul_dw_chunks.json"
  A="python3 scripts/bench_agent.py --variants infopower-nwj --dtypes bfloat16 --unroll 15 --hoist 1 --no-flops --compile-workers 3"
  timeout 200 $A --seeds 8 --no-single --dw-chunks 1,8,16 --iters 20 --out "$OUT/agent_dw_chunks_s8.json"
  timeout 150 $A --seeds 0 --dw-chunks 1,8,16 --iters 50 --out "$OUT/agent_dw_chunks_single.json"
  ;;
21)
  # Where the 8-seed bf16 update's 43.3 ms go now (H200, fifty-second session: unroll 15, hoist,
  # the GPU's alignments, value_once, trim; XLA flags do not move it, part 16). The last 8-seed
  # trace is the thirty-sixth session's (H100, 67.8 ms: encoder 19.1, behavior 16.3, imagine
  # 15.3, observe 6.3) from before unroll 15, the hoist, the alignments, value_once and the trim.
  # First the parts timed alone (defaults: command buffers on), then the update traced with
  # command buffers off so each kernel keeps its scope (launch-bound parts read longer).
  # Prediction (H200): update ~43 ms with defaults, ~46-50 traced; encoder (forward + both
  # gradients) 12-15 ms, the largest region; imagine + behavior 13-17 together; observe 4-6;
  # the optimizer 1-2. ~200 s with the compiles.
  P="python3 scripts/profile_agent.py --dtypes bfloat16 --seeds 8 --conv-impl auto --iters 10 \
    --set scan_unroll=15 --set hoist_scan_grads=true"
  timeout 200 $P --parts encoder,model,behavior,update --out "$OUT/prof_s8_bf16_s52.json"
  XLA_FLAGS="$(echo ${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=)" timeout 200 \
    $P --parts update --trace --trace-iters 3 --out "$OUT/prof_s8_bf16_s52_trace.json"
  ;;
19)
  # Done (H200, forty-ninth session, three calls of 580 + 420 + 290 s: every step finished, the
  # table is whole; BENCHMARKS.md). Kept as the pattern for resumable parts.
  # Every row issue 2's GPU table still owed, parts 7 and 17 merged and resumable: run it as
  # `DEADLINE=$(($(date +%s) + 580)) bash scripts/gpu_pending.sh 19` in one call and again in
  # the next on the same warm machine; finished steps are skipped. Carry .gpu_cache too
  # (scripts/prerecord_agent_videos.py: the natural setting's agent-behind-agent videos recorded
  # on the CPU under the GPU's keys, so no step spends device time recording them: quadruped ~70 s).
  # Owed: quadruped composite 8192, physics 1024, render and composite 1, 64, 1024; cheetah render
  # and composite 1, 64, composite 1024; walker render and composite 1024 with the fused kernel
  # (its 1024 rows are the first session's XLA renderer); cartpole composite 1024.
  # Predictions (H100), besides parts 7 and 17's (docs/PERF_NOTES.md, forty-eighth and
  # forty-ninth sessions): make_s < 2 s in every composite row (the videos
  # from the cache); with --compile-workers N the step's wall ~ the longest of its compiles plus
  # the timings, if XLA:GPU compiles outside the GIL (16 cores); cartpole composite 1024 within
  # 10% of its render 1024.
  step q8192 200 $B --tasks quadruped-walk --batch-sizes 8192 --modes composite --out "$OUT/env_quadruped_8192.json"
  step q1024 220 $B --tasks quadruped-walk --batch-sizes 1024 --modes physics,render,composite \
    --compile-workers 3 --out "$OUT/env_quadruped_1024.json"
  step qsmall 200 $B --tasks quadruped-walk --batch-sizes 1,64 --modes render,composite \
    --compile-workers 4 --out "$OUT/env_quadruped_small.json"
  step csmall 200 $B --tasks cheetah-run --batch-sizes 1,64 --modes render,composite --compile-workers 4 \
    --out "$OUT/env_cheetah_small.json"
  step c1024 170 $B --tasks cheetah-run --batch-sizes 1024 --modes composite --out "$OUT/env_cheetah_1024.json"
  step w1024 180 $B --tasks walker-walk --batch-sizes 1024 --modes render,composite --compile-workers 2 \
    --out "$OUT/env_walker_1024.json"
  step cp1024 90 $B --tasks cartpole-balance_sparse --batch-sizes 1024 --modes composite \
    --out "$OUT/env_cartpole_1024.json"
  ;;
esac
