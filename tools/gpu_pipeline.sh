#!/usr/bin/env bash
# The GPU evidence runs, one phase per device call (each < 10 min), on the lent CUDA host after
# `bash .gpuA/stage.sh` (README "GPU usage"). Phases build on each other's outputs/ (kept on a warm machine):
#   experts   batched PPO experts, one per clip of $CLIPS, in one process, for $MIN minutes (RESUME=1: go on
#             from the last checkpoint of an earlier call on the same warm machine; EVAL=1: their eval after)
#   distill   eval of the experts ($EXPERTS, default outputs/expert_gpu/experts) + flow DAgger, MLP DAgger and
#             multi-motion PPO side by side ($MIN each; RUNS= a subset of "flow mlp ppo"), evals
#   residual  residual PPO ablations on the flow student ($BASE, default the distill phase's run) side by side ($MIN each;
#             RESIDUAL_RUNS= a subset of "full no_motor no_dr no_power" and of the names RESIDUAL_VARIANTS defines,
#             RESUME=1 goes on, EVAL=0 skips the evals),
#             evals under the envelope, a slim fp16 copy of the full residual checkpoint (in parts) for ONNX export
#   bench     GPU-only tests, then env throughput at $WORLDS (default 8192) with env.compile off and on (and on
#             with the expert stage's observation groups policy + critic only; BENCH_VARIANTS), then
#             tools/env_profile.py (GPU time of one env step by phase and kernel)
#   ppo_profile  tools/ppo_profile.py on the batched experts of $CLIPS: one PPO iteration's wall-clock by phase
#   teacher   ExBody2 teacher (privileged PPO, reward=$TEACHER_REWARD (exbody2), motor-strength DR) on $CLIPS for $MIN min, and
#             beside it the CVAE motion synthesis on all of shared_motions (SYNTH=0: none)
#   students  ExBody2 students from that teacher side by side ($MIN each): H=10 DAgger, H=10 without DAgger,
#             H=0, H=25; evals of teacher and students with ExBody2 metrics; curation scores of shared_motions
#             (CURATE=0: none)
#   curate    curation of shared_motions by that teacher, ExBody2's protocol: one PPO policy ($CURATE_ITERATIONS
#             iterations, $CURATE_SEEDS seeds, $CURATE_JOBS at once) per distinct curated set and one on all
#             candidates, scored on the held-out clips
#   expert_ab experts on $AB_CLIPS (one clip, or several: batched) side by side, one run per ';'-separated override
#             set in $VARIANTS (default: the project's | rewards.only_positive=true | stage.init_noise_std=1.0
#             (BeyondMimic)), $MIN each; EVAL=1: each run's eval after
# Everything that must come back is packed into $OUT (at most 8 files of 16 MiB).
#   OUT=$OUT bash tools/gpu_pipeline.sh experts
# Dry run of the plumbing on the CPU: DEVICE=cpu WORLDS=16 MIN=0.05 EXTRA="stage.size=tiny" EVAL_EXTRA="num_rollouts=1"
set -uo pipefail
PHASE=${1:?phase: experts | distill | residual | teacher | students | curate | bench | ppo_profile | expert_ab}
OUT=${OUT:-gpu_out}; mkdir -p "$OUT"
mkdir -p outputs   # a fresh source snapshot (git archive) has none; every phase logs into it
MIN=${MIN:-6}
DEVICE=${DEVICE:-cuda}; EXTRA=${EXTRA:-}; EVAL_EXTRA=${EVAL_EXTRA:-}   # EXTRA: distill / residual overrides
EXPERT_EXTRA=${EXPERT_EXTRA:-}; TEACHER_EXTRA=${TEACHER_EXTRA:-}             # overrides of the experts / teacher phases
SYNTH_EXTRA=${SYNTH_EXTRA:-}; CURATE_EXTRA=${CURATE_EXTRA:-}
if [ "$DEVICE" != cpu ]; then bash .gpuB/install.sh > "$OUT/install.txt" 2>&1 || { cat "$OUT/install.txt"; exit 3; }; fi
# GIT_PYTHON_REFRESH: the host has no git binary; rsl-rl imports GitPython for its code-state log
export PYTHONPATH=/tmp/site:$PWD WARP_CACHE_PATH=/tmp/warp-cache PYTHONUNBUFFERED=1 GIT_PYTHON_REFRESH=quiet
# Warp's kernel cache from an earlier machine (compiling the kernels costs ~90 s of every fresh machine): carry
# .gpuD/warp_cache.tgz (saved into $OUT below when small enough to come back) with the first pipeline call
if [ -f .gpuD/warp_cache.tgz ] && [ ! -d /tmp/warp-cache ]; then tar xzf .gpuD/warp_cache.tgz -C /tmp; fi
# PRETEST=1: the CUDA-graph PPO update's GPU test before the phase (a wrong replay would spoil a training call)
if [ "${PRETEST:-0}" = 1 ]; then
  PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 python3 -m pytest -q -p no:cacheprovider tests/algorithms/test_ppo_cuda_graph.py 2>&1 \
    | tail -5 | tee "$OUT/pretest.txt"
fi
CLIPS=${CLIPS:-"walk__gmt_walk_stand dance__J_ShortDance16_JazzWalk dance__gmt_dance_waltz jump__asap_jump_forward_level1
  jump__asap_side_jump_level2 martial__asap_kick_level1 martial__asap_kick_level3 martial__M_ShortMove12"}
train() { python3 -m omnixtreme.train device=$DEVICE "$@"; }
evaluate() { python3 -m omnixtreme.eval device=$DEVICE $EVAL_EXTRA "$@"; }
log() { tr '\r' '\n' | grep -v "^Warp\|^Module\|^$" | tail -n "${1:-8}"; }

clip_folder() {  # clip_folder [folder [clips...]]: the clips (default $CLIPS) and their index rows (fps) in gpu_clips/
  local dest=${1:-gpu_clips}; shift $(( $# > 0 ? 1 : 0 )); local clips=${*:-$CLIPS}
  # a warm machine keeps the last call's folder: clips it held but $CLIPS lacks would load without an index row
  rm -rf "$dest"; mkdir -p "$dest"
  head -1 shared_motions/index.csv > "$dest/index.csv"
  for c in $clips; do cp "shared_motions/$c.csv" "$dest/"; grep "^$c.csv," shared_motions/index.csv >> "$dest/index.csv"; done
}

case "$PHASE" in
experts)
  [ "$DEVICE" = cpu ] || nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
  clip_folder
  # RESUME on a fresh machine: carry .gpuE/ holding the expert_resume.tgz.part-* an earlier experts call returned
  # (or $RESUME_DIR: a folder an earlier call copied them to, when .gpuE cannot travel beside .gpuB)
  parts=${RESUME_DIR:-.gpuE}/expert_resume.tgz.part-
  if [ -n "${RESUME:-}" ] && [ ! -d outputs/expert_gpu ] && ls "$parts"* > /dev/null 2>&1; then
    cat "$parts"* | tar xzf -
  fi
  train stage=expert stage.batched=true motion=gpu_clips num_envs=${WORLDS:-8192} stage.max_iterations=100000 \
    stage.max_minutes=$MIN stage.save_interval=100 run_name=expert_gpu ${RESUME:+resume=true} $EXPERT_EXTRA 2>&1 | log 12 \
    | tee "$OUT/expert_train.txt"
  # EVAL=1: the experts' App. H eval in the same call (~2 min on an H100; tools/gpu_results.py experts reads it)
  if [ "${EVAL:-0}" = 1 ]; then
    evaluate checkpoint=outputs/expert_gpu/experts out=outputs/eval/experts 2>&1 | log 14 | tee -a "$OUT/expert_train.txt"
  fi
  tar czf "$OUT/expert_gpu.tgz" outputs/expert_gpu/{history.json,summary.json,experts,.hydra} \
    $([ -d outputs/eval/experts ] && echo outputs/eval/experts)
  # what a later machine needs to go on (RESUME=1 with .gpuE/): the last full checkpoint + sampler state, in parts
  if [ "${RESUME_PARTS:-1}" != 0 ]; then   # RESUME_PARTS=0: a short run that nobody will resume
    tar czf /tmp/expert_resume.tgz outputs/expert_gpu/{history.json,sampler_state.pt,.hydra} \
      "$(ls outputs/expert_gpu/model_*.pt | sort -V | tail -1)"
    split -b 15M /tmp/expert_resume.tgz "$OUT/expert_resume.tgz.part-"
  fi
  rm -f "$OUT/install.txt"   # at most 8 files come back; the install went fine if training ran
  ;;
distill)
  EXPERTS=${EXPERTS:-outputs/expert_gpu/experts}   # e.g. EXPERTS=data/experts/h100_8clips_adaptive (the committed ones)
  RUNS=${RUNS:-"flow mlp ppo"}   # a subset (e.g. RUNS=flow: the flow student alone on the card) skips the experts' eval
  clip_folder
  [ "$RUNS" = "flow mlp ppo" ] && evaluate checkpoint=$EXPERTS out=outputs/eval/experts > outputs/eval_experts.txt 2>&1 &
  common=(experts=$EXPERTS num_envs=${WORLDS:-4096} stage.max_iterations=100000 stage.max_minutes=$MIN
          stage.buffer_size=2000000 stage.buffer_dtype=float16 stage.batch_size=4096 stage.gradient_steps=32
          stage.beta_decay_iterations=30 stage.save_interval=100 $EXTRA)
  runs=()
  for r in $RUNS; do
    case $r in
    flow|mlp) train stage=distill "${common[@]}" stage.student=$r run_name=distill_${r}_gpu > outputs/distill_$r.txt 2>&1 &
              runs+=(distill_${r}_gpu) ;;
    ppo) train stage=expert motion=gpu_clips num_envs=${WORLDS:-4096} stage.max_iterations=100000 stage.max_minutes=$MIN \
           stage.save_interval=100 run_name=ppo_multi_gpu > outputs/ppo_multi.txt 2>&1 &
         runs+=(ppo_multi_gpu) ;;
    *) echo "RUNS: unknown run '$r' (flow | mlp | ppo)"; exit 2 ;;
    esac
  done
  wait
  for r in "${runs[@]}"; do
    evaluate checkpoint=outputs/$r out=outputs/eval/$r > outputs/eval_$r.txt 2>&1 &
  done
  wait
  for f in outputs/{eval_experts,distill_flow,distill_mlp,ppo_multi,eval_*_gpu}.txt; do
    [ -f "$f" ] && { echo "== $f"; log 6 < "$f"; }
  done | tee "$OUT/distill_logs.txt"
  keep=(); for r in "${runs[@]}"; do
    case $r in ppo_multi_gpu) keep+=(outputs/$r/{history.json,summary.json,experts,.hydra}) ;;
               *) keep+=(outputs/$r/{history.json,summary.json}) ;; esac
  done
  tar czf "$OUT/distill_gpu.tgz" outputs/eval "${keep[@]}"
  # the flow student itself (fp16, ~33 MB, in parts) for ONNX export, latency and sim2sim on the CPU
  if [ -d outputs/distill_flow_gpu ]; then
    slim=$(python3 tools/slim_checkpoint.py outputs/distill_flow_gpu outputs/distill_flow_slim | tee -a "$OUT/distill_logs.txt" \
      | sed 's/.* -> \(.*\) (.*/\1/')
    split -b 15M "$slim" "$OUT/flow_$(basename "$slim").part-"   # rejoin: cat flow_<name>.part-* > <run>/<name>
  fi
  ;;
residual)
  clip_folder
  # BASE: the flow student (run folder or student_<it>.pt; default: the distill phase's run on this machine), e.g. a
  # slim copy an earlier distill call returned, carried in .gpuF/ on a fresh machine
  base=${BASE:-outputs/distill_flow_gpu}
  common=(base=$base motion=gpu_clips num_envs=${WORLDS:-4096} stage.max_iterations=100000 stage.max_minutes=$MIN
          stage.critic_warmup_iterations=${WARMUP:-20} stage.save_interval=100 $EXTRA)
  # RESIDUAL_RUNS: which Tab. IV rows train (side by side); e.g. "full" alone for a long run over several calls
  # (RESUME=1 goes on from each run's last checkpoint, EVAL=0 skips the evals of an intermediate call)
  declare -A ablation=([full]="" [no_motor]=stage.motor_constraints=false [no_dr]=stage.aggressive_dr=false
                       [no_power]=stage.power_penalty=false)
  # RESIDUAL_VARIANTS: further named runs, "name:overrides;name:overrides" (e.g. an A/B of the PPO step size:
  # "fixed_lr:stage.ppo.schedule=fixed;std02:stage.init_noise_std=0.2"); each name then goes into RESIDUAL_RUNS
  IFS=';' read -ra res_variants <<< "${RESIDUAL_VARIANTS:-}"
  for v in "${res_variants[@]}"; do
    [[ "$v" == *:* && -n "${v%%:*}" ]] || { echo "RESIDUAL_VARIANTS: '$v' is not name:overrides" >&2; exit 2; }
    ablation[${v%%:*}]="${v#*:}"
  done
  read -ra res_runs <<< "${RESIDUAL_RUNS:-full no_motor no_dr no_power}"
  full_ran=0; [[ " ${res_runs[*]} " == *" full "* ]] && full_ran=1   # the Tab. II eval and the slim copy need it
  for r in "${res_runs[@]}"; do
    [ -n "${ablation[$r]+set}" ] || { echo "RESIDUAL_RUNS: unknown run '$r' (${!ablation[*]})" >&2; exit 2; }
    train stage=residual "${common[@]}" ${ablation[$r]} ${RESUME:+resume=true} run_name=residual_$r \
      > outputs/residual_$r.txt 2>&1 &
  done
  wait
  if [ "${EVAL:-1}" != 0 ]; then
    # Tab. IV: every row under the actuation-aware plant (envelope + friction) and aggressive DR
    evaluate checkpoint=$base actuator=envelope dr=aggressive out=outputs/eval_res/distill_flow_gpu \
      > outputs/evalres_distill_flow_gpu.txt 2>&1 &
    for r in "${res_runs[@]}"; do
      evaluate checkpoint=outputs/residual_$r actuator=envelope dr=aggressive out=outputs/eval_res/residual_$r \
        > outputs/evalres_residual_$r.txt 2>&1 &
    done
    # Tab. II row "+ residual": the clips' own training conditions (as the other Tab. II rows)
    if [ "$full_ran" = 1 ]; then
      evaluate checkpoint=outputs/residual_full out=outputs/eval_res/residual_full_train > outputs/evalres_train.txt 2>&1 &
    fi
    wait
  fi
  for f in outputs/residual_*.txt outputs/evalres_*.txt; do echo "== $f"; log 6 < "$f"; done | tee "$OUT/residual_logs.txt"
  if [ "$full_ran" = 1 ]; then
    slim=$(python3 tools/slim_checkpoint.py outputs/residual_full outputs/residual_full_slim | tee -a "$OUT/residual_logs.txt" \
      | sed 's/.* -> \(.*\) (.*/\1/')
    split -b 15M "$slim" "$OUT/$(basename "$slim").part-"   # rejoin: cat <name>.part-* > outputs/residual_full_slim/<name>
  fi
  tar czf "$OUT/residual_gpu.tgz" outputs/eval_res outputs/residual_*/{history.json,summary.json}
  ;;
teacher)
  clip_folder
  [ "${SYNTH:-1}" = 0 ] || python3 -m omnixtreme.synth motions=shared_motions out=outputs/synth_gpu device=$DEVICE \
    steps=${SYNTH_STEPS:-3000} num_clips=4 seconds=10 $SYNTH_EXTRA > outputs/synth.txt 2>&1 &
  # TEACHER_REWARD=beyondmimic: a teacher that tracks precisely (the decoupled reward tolerates ~0.1 m, ~0.3 rad)
  train stage=teacher reward=${TEACHER_REWARD:-exbody2} motion=gpu_clips num_envs=${WORLDS:-8192} stage.max_iterations=100000 \
    stage.max_minutes=$MIN stage.save_interval=100 run_name=teacher_gpu "+dr_overrides.motor_strength=[0.9,1.1]" \
    ${RESUME:+resume=true} $TEACHER_EXTRA > outputs/teacher.txt 2>&1
  wait
  for f in outputs/{teacher,synth}.txt; do [ -f "$f" ] && echo "== $f" && log 6 < "$f"; done | tee "$OUT/teacher_logs.txt"
  tar czf "$OUT/teacher_gpu.tgz" outputs/teacher_gpu/{history.json,summary.json,.hydra} $(ls outputs/synth_gpu/report.* 2>/dev/null) \
    $(ls outputs/teacher_gpu/model_*.pt | sort -V | tail -1)
  ;;
students)
  clip_folder
  common=(stage.teacher=outputs/teacher_gpu reward=exbody2 motion=gpu_clips num_envs=${WORLDS:-2048}
          stage.max_iterations=100000 stage.max_minutes=$MIN stage.buffer_size=1000000 stage.batch_size=4096
          stage.gradient_steps=32 stage.beta_decay_iterations=30 stage.save_interval=100 $EXTRA)
  train stage=student "${common[@]}" stage.history_length=10 run_name=student_h10 > outputs/student_h10.txt 2>&1 &
  train stage=student "${common[@]}" stage.history_length=10 stage.dagger=false run_name=student_h10_bc \
    > outputs/student_h10_bc.txt 2>&1 &
  train stage=student "${common[@]}" stage.history_length=0 run_name=student_h0 > outputs/student_h0.txt 2>&1 &
  train stage=student "${common[@]}" stage.history_length=25 run_name=student_h25 > outputs/student_h25.txt 2>&1 &
  wait
  for r in teacher_gpu student_h10 student_h10_bc student_h0 student_h25; do
    evaluate checkpoint=outputs/$r exbody2_metrics=true out=outputs/eval_exb/$r > outputs/evalexb_$r.txt 2>&1 &
  done
  [ "${CURATE:-1}" = 0 ] || python3 -m omnixtreme.curate motions=shared_motions policy=outputs/teacher_gpu heldout=none \
    device=$DEVICE out=outputs/curate_gpu $CURATE_EXTRA > outputs/curate.txt 2>&1 &
  wait
  for f in outputs/student_*.txt outputs/evalexb_*.txt outputs/curate.txt; do [ -f "$f" ] && echo "== $f" && log 6 < "$f"
  done | tee "$OUT/students_logs.txt"
  tar czf "$OUT/students_gpu.tgz" outputs/eval_exb outputs/student_*/{history.json,summary.json} \
    $(ls outputs/curate_gpu/{manifest.json,report.json,report.md,*.png} 2>/dev/null)
  ;;
curate)
  # ExBody2's protocol: one policy trained per distinct curated set, scored on the held-out clips (curate.py)
  python3 -m omnixtreme.curate motions=shared_motions policy=outputs/teacher_gpu heldout=train device=$DEVICE \
    train_iterations=${CURATE_ITERATIONS:-150} train_seeds=${CURATE_SEEDS:-1} train_jobs=${CURATE_JOBS:-3} \
    train_num_envs=${WORLDS:-4096} \
    out=outputs/curate_gpu $CURATE_EXTRA \
    > outputs/curate.txt 2>&1
  log 20 < outputs/curate.txt | tee "$OUT/curate_logs.txt"
  tar czf "$OUT/curate_gpu.tgz" $(ls outputs/curate_gpu/{manifest.json,report.json,report.md,*.png} 2>/dev/null)
  ;;
expert_ab)
  clip_folder; mkdir -p outputs
  # AB_CLIPS: one clip = a single expert per variant; several = batched experts (one per clip) per variant
  read -ra ab_clips <<< "${AB_CLIPS:-${AB_CLIP:-dance__J_ShortDance16_JazzWalk}}"
  if [ "${#ab_clips[@]}" -gt 1 ]; then
    clip_folder ab_clips "${ab_clips[@]}"
    ab_motion=(motion=ab_clips stage.batched=true)
  else
    ab_motion=(motion=gpu_clips/${ab_clips[0]}.csv)
  fi
  IFS=';' read -ra variants <<< "${VARIANTS:-baseline=true;rewards.only_positive=true;stage.init_noise_std=1.0}"
  i=0
  for v in "${variants[@]}"; do
    overrides=(); [ "$v" = baseline=true ] || read -ra overrides <<< "$v"
    train stage=expert "${ab_motion[@]}" num_envs=${WORLDS:-4096} stage.max_iterations=100000 stage.max_minutes=$MIN \
      run_name=expert_ab_$i "${overrides[@]}" > outputs/expert_ab_$i.txt 2>&1 &
    echo "expert_ab_$i: $v" >> "$OUT/expert_ab_variants.txt"; i=$((i + 1))
  done
  wait
  for f in outputs/expert_ab_*.txt; do echo "== $f"; log 3 < "$f"; done | tee "$OUT/expert_ab_logs.txt"
  # EVAL=1: every variant's experts under their own training DR and noise (App. H), side by side
  if [ "${EVAL:-0}" = 1 ]; then
    for ((j = 0; j < i; j++)); do
      evaluate checkpoint=outputs/expert_ab_$j/experts out=outputs/expert_ab_$j/eval > outputs/expert_ab_eval_$j.txt 2>&1 &
    done
    wait
    for f in outputs/expert_ab_eval_*.txt; do echo "== $f"; log 14 < "$f"; done | tee -a "$OUT/expert_ab_logs.txt"
  fi
  tar czf "$OUT/expert_ab.tgz" outputs/expert_ab_*/{history.json,summary.json} $(ls outputs/expert_ab_*/eval/eval.json 2>/dev/null)
  ;;
ppo_profile)
  clip_folder
  # where one PPO iteration's wall-clock goes (env / act / storage / logging / update; host syncs of the update)
  python3 tools/ppo_profile.py --device cuda --worlds ${WORLDS:-8192} --motion gpu_clips $EXPERT_EXTRA \
    --out "$OUT/ppo_profile.json" 2>&1 | log 40
  ;;
bench)
  # BENCH_VARIANTS / TESTS=0 / PROFILE=0: a shorter call when device time is short
  [ "${TESTS:-1}" = 0 ] || PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 python3 -m pytest -q -p no:cacheprovider tests/sim/test_bench_and_cuda.py \
    tests/envs/test_graphed_step.py tests/algorithms/test_ppo_cuda_graph.py 2>&1 | tail -15 | tee "$OUT/gpu_tests.txt"
  # compile off / on and the expert stage's observation groups, in one call (a variant listed twice: a repeat,
  # bench_<name>_r2.json); most wanted first (a call cut by its
  # time limit still returns what is in $OUT). ';'-separated override sets. +observations.groups=[policy,critic]: the env as the expert stage (and mjlab's
  # tracking task) runs it, without the distillation student's 1504-D history group the default env also computes
  IFS=';' read -ra variants <<< "${BENCH_VARIANTS:-compile=false;compile=true;compile=true +observations.groups=[policy,critic]}"
  for v in "${variants[@]}"; do
    read -ra overrides <<< "$v"
    name=$(echo "$v" | tr -d '+[]' | tr '=, ' '___' | sed 's/observations.groups/groups/; s/sim\.//g')
    n=1; base=$name; while [ -e "$OUT/bench_$name.json" ]; do n=$((n + 1)); name=${base}_r$n; done  # repeats of a variant
    python3 -m omnixtreme.bench device=cuda "num_worlds=[${WORLDS:-8192}]" "env_graph_modes=[true]" steps=100 \
      motion=shared_motions "${overrides[@]}" out="$OUT/bench_$name.json" 2>&1 | log 4
  done
  # where the step's GPU time goes (eager step, phases and kernels): what to cut next
  [ "${PROFILE:-1}" = 0 ] || python3 tools/env_profile.py --device cuda --worlds ${WORLDS:-8192} --motion shared_motions \
    --out "$OUT/env_profile.json" 2>&1 | log 30
  ;;
*) echo "unknown phase $PHASE" >&2; exit 2 ;;
esac
if [ "$DEVICE" != cpu ] && [ -d /tmp/warp-cache ] && [ ! -f "$OUT/warp_cache.tgz" ]; then
  tar czf /tmp/warp_cache.tgz -C /tmp warp-cache
  size=$(stat -c %s /tmp/warp_cache.tgz)
  if [ "$size" -lt 15000000 ] && [ "$(ls "$OUT" | wc -l)" -lt 8 ]; then cp /tmp/warp_cache.tgz "$OUT/"; fi
  echo "warp kernel cache: $size bytes compressed"
fi
ls -la "$OUT"
