#!/usr/bin/env bash
# The cpu preset against half as many gradient steps of twice the batch (the same transitions
# sampled per env step), seeds 0 to 2, all six runs at once on one GPU (docs/benchmarks.md,
# "Learner ablation"): does the 2-core CPU's run get shorter without learning slower?
# Usage: [LIMIT_S=540] bash docs/runs/2026-12-22-cpu-batch-sweep.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-540}" python3 -m train.ablation --preset cpu --seeds 0 1 2 --parallel 6 --out "$out" \
  --variant "preset=$common" \
  --variant "batch128-ratio8=$common --config.batch-size 128 --config.replay-ratio 0.125" || true
