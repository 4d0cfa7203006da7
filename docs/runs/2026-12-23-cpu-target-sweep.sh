#!/usr/bin/env bash
# Wave 3 of docs/runs/2026-12-23-cpu-data-sweep.sh: the cpu preset as it now is (96 envs, 1/12,
# 192k env steps, Adam's step size falling to 0) on six more seeds (3 to 8), and its target
# network copied every 125 or 500 gradient steps or Polyak-averaged, seeds 0 to 2; 15 runs at
# once on one GPU (docs/benchmarks.md, "Learner ablation"). Evaluations every 25 epochs.
# Usage: [LIMIT_S=560] bash docs/runs/2026-12-23-cpu-target-sweep.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 3 4 5 6 7 8 --parallel 6 --out "$out/seeds" \
  --variant "preset=$common" &
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 --parallel 9 --out "$out/target" \
  --variant "polyak=$common --config.target-update polyak --config.polyak-tau 0.005" \
  --variant "target125=$common --config.target-period 125" \
  --variant "target500=$common --config.target-period 500" &
wait
