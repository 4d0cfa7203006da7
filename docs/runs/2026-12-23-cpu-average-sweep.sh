#!/usr/bin/env bash
# Stability of the cpu preset's greedy policy: the preset against the same grading (and
# exporting) a moving average of its online weights (`--config.policy-average-tau`), with the
# hard target or a Polyak-averaged one; evaluations of 256 episodes every 25 epochs; 15 runs
# at once on one GPU (docs/benchmarks.md, "Stability of the greedy policy").
# Usage: [LIMIT_S=560] bash docs/runs/2026-12-23-cpu-average-sweep.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 3 4 5 --parallel 6 --out "$out/a" \
  --variant "average-t001=$common --config.policy-average-tau 0.001" &
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 3 4 5 --parallel 3 --out "$out/b" \
  --variant "preset=$common" &
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 --parallel 6 --out "$out/c" \
  --variant "average-t0005=$common --config.policy-average-tau 0.0005" \
  --variant "polyak-average-t001=$common --config.target-update polyak --config.policy-average-tau 0.001" &
wait
