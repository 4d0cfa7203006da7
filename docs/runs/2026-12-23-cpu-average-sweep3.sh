#!/usr/bin/env bash
# Third round of docs/runs/2026-12-23-cpu-average-sweep.sh: the two leads, a Polyak-averaged
# target (tau 0.005) and the averaged policy (tau 0.001, on the hard-copy target), on six fresh
# seeds (6 to 11) chosen before any run; evaluations of 256 episodes every 25 epochs; 12 runs at
# once on one GPU.
# Usage: [LIMIT_S=560] bash docs/runs/2026-12-23-cpu-average-sweep3.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 6 7 8 9 10 11 --parallel 12 --out "$out/f" \
  --variant "polyak=$common --config.target-update polyak --config.polyak-tau 0.005" \
  --variant "average=$common --config.target-update hard --config.target-period 250 --config.policy-average-tau 0.001"
