#!/usr/bin/env bash
# Stability of the cpu preset's greedy policy: the preset (hard target copy every 250 gradient
# steps) against a Polyak-averaged target (tau 0.005), against grading and exporting a moving
# average of the online weights (`--config.policy-average-tau 0.001`), and both; evaluations of
# 256 episodes every 25 epochs; 15 runs at once on one GPU (docs/benchmarks.md, "Stability on
# the CPU"). Preset seeds 0 to 2 are in docs/runs/2026-12-23-cpu-lr-sweep-results.json
# (data3x-lr0).
# Usage: [LIMIT_S=560] bash docs/runs/2026-12-23-cpu-average-sweep.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
polyak="--config.target-update polyak --config.polyak-tau 0.005"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 3 4 5 --parallel 6 --out "$out/a" \
  --variant "polyak=$common $polyak" &
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 3 4 5 --parallel 3 --out "$out/b" \
  --variant "preset=$common" &
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 --parallel 6 --out "$out/c" \
  --variant "average=$common --config.policy-average-tau 0.001" \
  --variant "polyak-average=$common $polyak --config.policy-average-tau 0.001" &
wait
