#!/usr/bin/env bash
# One device call for issue 7: benchmarks/env_latency.py on the GPU machine (plan gpu-core by default).
# From the device tool: command "bash benchmarks/device_env_latency.sh", carry [".whl"].
set -uo pipefail
source benchmarks/device_env.sh
python3 benchmarks/env_latency.py --plan "${LATENCY_PLAN:-gpu-core}" --out "$OUT/latency" \
  --deadline "${LATENCY_DEADLINE:-240}" --compile-deadline "${LATENCY_COMPILE_DEADLINE:-110}" --mp-reserve 45 \
  2>&1 | grep --line-buffered -v -i "warn" | tee "$OUT/latency.log"
