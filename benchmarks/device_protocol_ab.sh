#!/usr/bin/env bash
# One device call of the protocol A/B (benchmarks/protocol_ab.py), its jobs side by side on the one GPU, all
# stopped (SIGTERM, after their last checkpoint) before AB_DEADLINE seconds from the start of this script.
# Every job's directory, with the latest checkpoint of each unfinished one, comes back packed as $OUT/ab.tar.xz.aa,
# .ab, ... (15 MiB pieces, benchmarks/pack_state.sh): a job cut short continues in the next call, on the same warm
# machine from /tmp/ab, on a fresh one from what came back: AB_RESTORE names the pieces' prefix (or one
# .tar.xz) in the working tree, e.g. a committed benchmarks/results/.../in-flight/ant-jax-E1.tar.xz.
#   AB_JOBS="halfcheetah:1:warp halfcheetah:16:warp" AB_DEADLINE=540 bash benchmarks/device_protocol_ab.sh
# AB_JOBS: TASK:E:IMPL ... (default "ant:16:jax ant:1:jax"); AB_SEEDS (30), AB_STEPS (307200). AB_COST:
# EXPERIMENT:TASK ... sweeps at the fast scale (MJX's JAX implementation) run beside them for their stage timings
# (stages/*.json), packed without their checkpoints (too large) as $OUT/cost.tar.xz; resumed on a warm machine.
# With .warpa/.warpb carried (benchmarks/warp_wheel.sh) the pieces are stashed; AB_WARP=1 installs warp.
# AB_CODE: a tar.xz of the package and this A/B's script at the commit a restored run began with (a checkpoint
# resumes only into the train state of the code that wrote it), made here and carried:
#   git archive COMMIT discount_jax benchmarks/protocol_ab.py | xz > .ab-code.tar.xz   (AB_CODE=.ab-code.tar.xz)
set -uo pipefail
source benchmarks/device_env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.csv" 2>/dev/null
{ [ -d .warpa ] || [ -d .warpb ]; } && bash benchmarks/device_warp.sh stash > /dev/null
if [ "${AB_WARP:-0}" = 1 ] && [ ! -d /tmp/site/warp ]; then bash benchmarks/device_warp.sh install || exit 1; fi
if [ -n "${AB_RESTORE:-}" ] && [ ! -d /tmp/ab ]; then
  mkdir -p /tmp/ab && cat "$AB_RESTORE"* | tar -xJ -C /tmp/ab && echo "restored /tmp/ab from $AB_RESTORE" | tee -a "$OUT/ab.log"
fi
mkdir -p /tmp/ab/logs
script=benchmarks/protocol_ab.py
if [ -n "${AB_CODE:-}" ]; then
  rm -rf /tmp/ab-code && mkdir -p /tmp/ab-code && tar -xJf "$AB_CODE" -C /tmp/ab-code || exit 1
  script=/tmp/ab-code/benchmarks/protocol_ab.py
  echo "the A/B runs the code of $AB_CODE" | tee -a "$OUT/ab.log"
fi
deadline=${AB_DEADLINE:-540}
jobs=(${AB_JOBS:-ant:16:jax ant:1:jax})
costs=(${AB_COST:-})
n=$(( ${#jobs[@]} + ${#costs[@]} ))
export XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.85 / ${DEVICE_PROCS:-$n}, 3))")  # DEVICE_PROCS: all processes on the GPU when another script shares the call
pids=()
for job in "${jobs[@]}"; do
  IFS=: read -r task envs impl <<< "$job"
  chunk=5; [ "$envs" -gt 1 ] && chunk=25
  ( [ -n "${AB_CODE:-}" ] && export PYTHONPATH=/tmp/site:/tmp/ab-code
    timeout --signal=TERM --kill-after=30 $((deadline - SECONDS)) python3 "$script" run --task "$task" \
      --envs "$envs" --mjx-impl "$impl" --seeds "${AB_SEEDS:-30}" --steps "${AB_STEPS:-307200}" --chunk "$chunk" \
      --out "/tmp/ab/$task-$impl" --resume >> "/tmp/ab/logs/$task-$impl-E$envs.log" 2>&1
    echo "$job: exit $? at $SECONDS s" | tee -a "$OUT/ab.log" ) &
  pids+=($!)
done
for cost in "${costs[@]}"; do
  IFS=: read -r experiment task <<< "$cost"
  dir="/tmp/cost/$experiment-$task"; resume=""; [ -d "$dir" ] && resume="--resume"
  mkdir -p /tmp/cost/logs
  ( timeout --signal=TERM --kill-after=30 $((deadline - SECONDS)) python3 -m discount_jax sweep "$experiment" --scale fast \
      --tasks "$task" --out "$dir" --no-progress --no-plot $resume >> "/tmp/cost/logs/$experiment-$task.log" 2>&1
    echo "$cost: exit $? at $SECONDS s" | tee -a "$OUT/ab.log" ) &
  pids+=($!)
done
wait "${pids[@]}"
nvidia-smi --query-gpu=memory.used --format=csv >> "$OUT/gpu.csv" 2>/dev/null
bash benchmarks/pack_state.sh /tmp/ab "$OUT/ab.tar.xz" | tee -a "$OUT/ab.log"
[ -d /tmp/cost ] && bash benchmarks/pack_state.sh /tmp/cost "$OUT/cost.tar.xz" --no-checkpoints | tee -a "$OUT/ab.log"
grep -h -v -i "warn" /tmp/ab/logs/*.log /tmp/cost/logs/*.log 2>/dev/null | tail -40
python3 benchmarks/protocol_ab.py summary /tmp/ab/* 2>/dev/null
ls -la "$OUT"; echo "done at $SECONDS s"
