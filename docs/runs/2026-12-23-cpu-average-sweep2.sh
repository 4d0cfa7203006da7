#!/usr/bin/env bash
# Second round of docs/runs/2026-12-23-cpu-average-sweep.sh: the averaged policy and
# Polyak + averaged policy on seeds 3 to 5 (paired with the preset and Polyak runs of the first
# round: the average leaves the training unchanged), and a faster Polyak target (tau 0.01) on
# seeds 0 to 5; evaluations of 256 episodes every 25 epochs; 15 runs at once on one GPU.
# Usage: [LIMIT_S=560] bash docs/runs/2026-12-23-cpu-average-sweep2.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
polyak="--config.target-update polyak --config.polyak-tau 0.005"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 3 4 5 --parallel 6 --out "$out/d" \
  --variant "average=$common --config.policy-average-tau 0.001" \
  --variant "polyak-average=$common $polyak --config.policy-average-tau 0.001" &
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 3 4 5 --parallel 6 --out "$out/e" \
  --variant "polyak-fast=$common --config.target-update polyak --config.polyak-tau 0.01" &
wait
