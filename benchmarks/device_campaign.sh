#!/usr/bin/env bash
# One device call of the reproduction campaign (discount_jax/campaign.py): the next CAMPAIGN_JOBS jobs (those in
# flight first: their sweep directories on this warm machine, or committed in reproduction/in-flight/), side by side on
# the one GPU, each a `discount-jax sweep ... --time-budget` that stops at a chunk boundary before the call's
# deadline with its state checkpointed. Every job's sweep directory comes back as $OUT/NAME.tar.xz (pieces
# .aa, .ab, ... of 15 MiB, benchmarks/pack_state.sh) with the latest checkpoint of its unfinished stage: a job's
# state is at most 30 MiB raw (campaign.STATE_BUDGET), so two or three jobs' come back and one or two go in
# again beside .whl-lean. Then, here: `bash benchmarks/campaign_ingest.sh FILES_AT`.
#   carry [".whl-lean"] (+ ".warpa" on a fresh machine's first call, ".warpb" alone on its second)
#   CAMPAIGN_JOBS=2 CAMPAIGN_DEADLINE=540 bash benchmarks/device_campaign.sh   (two 30-run programs keep an H200
#   busy: a third adds state to carry, not speed; BENCHMARKS.md "Reproduction cost")
# CAMPAIGN_ONLY: comma-separated job names to run instead of the plan's next ones.
set -uo pipefail
source benchmarks/device_env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.csv" 2>/dev/null
{ [ -d .warpa ] || [ -d .warpb ]; } && bash benchmarks/device_warp.sh stash > /dev/null
[ -d .warpb ] && [ ! -d /tmp/site/warp ] && { bash benchmarks/device_warp.sh install || exit 1; }
deadline=${CAMPAIGN_DEADLINE:-540}
work=/tmp/campaign
mkdir -p "$work" "$work/logs"
for pack in reproduction/in-flight/*.tar.xz.aa; do  # state carried back from an earlier machine, unless this one has it
  [ -e "$pack" ] || continue
  name=$(basename "$pack" .tar.xz.aa)
  [ -d "$work/$name" ] || { mkdir -p "$work/$name" && cat "reproduction/in-flight/$name".tar.xz.* | tar -xJ -C "$work/$name" \
    && echo "$name: restored from reproduction/in-flight/" | tee -a "$OUT/campaign.log"; }
done
flight=$(ls "$work" | grep -v '^logs$' | paste -sd, -)
warp=""; [ -d /tmp/site/warp ] || warp="--no-warp"
if [ -n "${CAMPAIGN_ONLY:-}" ]; then
  plan=$(for name in ${CAMPAIGN_ONLY//,/ }; do python3 -m discount_jax campaign next --count 1000 | grep "^$name "; done)
else
  plan=$(python3 -m discount_jax campaign next --count "${CAMPAIGN_JOBS:-2}" --in-flight "$flight" $warp)
fi
n=$(echo "$plan" | grep -c .)
[ "$n" -ge 1 ] || { echo "no job to run" | tee -a "$OUT/campaign.log"; exit 0; }
export XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.85 / ${DEVICE_PROCS:-$n}, 3))")  # DEVICE_PROCS: all processes on the GPU when another script shares the call
export JAX_COMPILATION_CACHE_DIR=/tmp/jax-cache  # a warm machine's next call compiles nothing again
pids=(); ran=()
while read -r name args; do
  [ -n "$name" ] || continue
  dir="$work/$name"
  [ -f "$dir/sweep.json" ] || python3 -m discount_jax campaign restore "$name" --out "$dir" > /dev/null
  resume=""; [ -f "$dir/sweep.json" ] && resume="--resume"
  echo "$name: $args $resume, $((deadline - SECONDS)) s left" | tee -a "$OUT/campaign.log"
  ran+=("$name")
  ( start=$SECONDS
    timeout --signal=TERM --kill-after=30 $((deadline - SECONDS + 30)) python3 -m discount_jax $args --out "$dir" \
      $resume --time-budget $((deadline - SECONDS)) --no-progress --no-plot >> "$work/logs/$name.log" 2>&1
    echo "$name: exit $? after $((SECONDS - start)) s" | tee -a "$OUT/campaign.log" ) &
  pids+=($!)
done <<< "$plan"
wait "${pids[@]}"
nvidia-smi --query-gpu=memory.used --format=csv >> "$OUT/gpu.csv" 2>/dev/null
for name in "${ran[@]}"; do
  dir="$work/$name"  # its new call records: how many programs shared the GPU in this call (the cost accounting)
  python3 -c "import sys; from discount_jax import campaign; campaign.mark_programs(sys.argv[1], int(sys.argv[2]))" \
    "$dir" "${DEVICE_PROCS:-$n}"
  cp "$work/logs/$name.log" "$dir/call.log" 2>/dev/null
  bash benchmarks/pack_state.sh "$dir" "$OUT/$name.tar.xz" | tee -a "$OUT/campaign.log"
done
grep -h -v -i "warn" "$work"/logs/*.log | tail -30
ls -la "$OUT"; echo "done at $SECONDS s"
