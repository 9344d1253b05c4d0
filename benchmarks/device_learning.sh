#!/usr/bin/env bash
# One device call: benchmarks/learning_vs_brax.py, our PPO against Brax's PPO at Brax's configuration (2048 envs,
# 327,680 steps per iteration), 3 seeds each, for each task of LEARN_TASKS in turn (default "halfcheetah ant"),
# one process per task, all under one deadline. From the device tool: command "bash benchmarks/device_learning.sh",
# carry [".whl"] (made by ../shared/device/make-wheels.sh), timeout_s 600. Results under $OUT/learning/
# (TASK.json, TASK.csv, TASK.png rewritten after every evaluation; TASK-TRAINER.json once a trainer is done), logs in
# $OUT/learning.log (warnings dropped) and $OUT/learning-full.log.
#
# Options (environment): LEARN_TASKS; LEARN_DEADLINE, seconds from the start of this script after which no new work
# starts (default 470; the script then finishes what runs: one Brax epoch and its evaluation, or one chunk of ours,
# at most about 40 s for halfcheetah); LEARN_ARGS, appended to every task's arguments (e.g. "--steps 5e6"; the last
# of a repeated option wins). Per task: halfcheetah --steps 2621440 --num-evals 3 (8 iterations, evaluations at 0,
# 1.31M and 2.62M steps); ant --steps 9830400 --num-evals 11 (30 iterations, an evaluation every 3); any other task
# the script's defaults (1e7 steps, 11 evaluations). JAX's persistent compilation cache (/tmp/jax-cache) lets Brax's
# second and third seed reuse the first's compiled programs (Brax builds them anew in every call: measured on the CPU,
# the second seed of Brax's `fast` task took 2.4 s against 15 s for the first); it is recorded in each TASK.json.
#
# Estimate (one H100; BENCHMARKS.md's rates, not yet measured end to end): Brax at this configuration 79,600 env
# steps/s on halfcheetah (MJX's own line-search loop; about 23 ms per env step at 2048 envs) and 599,000 on ant;
# ours 177,000 and 605,000 for one seed (chunked line search, about 9 ms per halfcheetah step), taken as about 2.5x
# the time per iteration for 3 seeds in one program (6,144 envs); a Brax evaluation of 128 envs x 1000 steps about
# 22 s on halfcheetah (21.8 ms per step at batch 150) and 2 s on ant; Brax's first epoch compiles for about 22 s
# and its evaluation program twice (its first two calls see differently sharded inputs on jax 0.11), 10-20 s each
# (a guess: 37-43 s each on the 2-core CPU, where our evaluation program compiled in 42 s and our chunk in 169 s).
#   halfcheetah: ours ~60 s trace and compile + 8 x 4.6 s + 3 x 8 s of evaluations = ~120 s; Brax seed 0 ~10 s
#   set-up + 22 + 20-40 s of compiles + 33 s training + 3 x 22 s evaluations = ~150-170 s, seeds 1 and 2 ~110 s
#   each from the cache: ~370-390 s; with the install and imports, ~510-530 s in all. If the third Brax seed is
#   still running at the deadline it stops at its next evaluation and keeps the points it has.
#   ant: ours ~60 + 30 x 1.4 + 11 x 3 s = ~135 s; Brax ~85 s for seed 0 (16 s of it training), ~50 s each after:
#   ~185 s; ~340 s in all.
# So one call holds halfcheetah's 3 seeds of both trainers (ant then finds the deadline passed and is skipped: run
# it in a second call with LEARN_TASKS=ant). NOTES.md's early raw MJX rate for ant (34 ms per step at 2048 envs) is
# 10x what Brax's own trainer measured later (599,000 steps/s = 3.4 ms per step of 2048 envs); if it held, ant's
# Brax evaluations alone would take 11 x 34 s per seed and the deadline would cut ant short.
set -uo pipefail
source benchmarks/device_env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.csv"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax-cache}
deadline=${LEARN_DEADLINE:-470}
for task in ${LEARN_TASKS:-halfcheetah ant}; do
  left=$((deadline - SECONDS))
  if [ "$left" -le 30 ]; then
    echo "device_learning: $task not started ($left s left of LEARN_DEADLINE=$deadline)" | tee -a "$OUT/learning.log"
    continue
  fi
  case "$task" in
    halfcheetah) args="--steps 2621440 --num-evals 3" ;;
    ant) args="--steps 9830400 --num-evals 11" ;;
    *) args="" ;;
  esac
  echo "device_learning: $task with $left s left: $args ${LEARN_ARGS:-}" | tee -a "$OUT/learning.log"
  python3 benchmarks/learning_vs_brax.py --task "$task" --out "$OUT/learning" --deadline "$left" $args \
    ${LEARN_ARGS:-} 2>&1 | tee -a "$OUT/learning-full.log" | grep --line-buffered -v -i "warn" | tee -a "$OUT/learning.log"
done
echo "device_learning: done after $SECONDS s" | tee -a "$OUT/learning.log"
