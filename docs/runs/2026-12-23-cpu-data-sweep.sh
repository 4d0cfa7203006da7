#!/usr/bin/env bash
# The cpu preset against more env steps at the same gradient steps (twice the envs, half the
# replay ratio), a wider network, and the max-pooled channels, seeds 0 to 2, every run at once
# on one GPU (docs/benchmarks.md, "Learner ablation"): which reaches 90% reliably within the
# 2-core CPU's ten minutes? The gradient steps fix the CPU's wall-clock; env steps cost little.
# Usage: [LIMIT_S=560] [PARALLEL=15] bash docs/runs/2026-12-23-cpu-data-sweep.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
data="--config.num-envs 64 --config.replay-ratio 0.125 --config.total-env-steps 128000 --config.buffer-size 100000 --config.epsilon-decay-steps 20000"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 --parallel "${PARALLEL:-15}" --out "$out" \
  --variant "preset=$common" \
  --variant "data2x=$common $data" \
  --variant "pool=$common --config.network.global-pool" \
  --variant "data2x-pool=$common $data --config.network.global-pool" \
  --variant "data2x-wide=$common $data --config.network.conv-features 32 64 --config.network.hidden 512" || true
