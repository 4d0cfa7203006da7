#!/usr/bin/env bash
# Wave 2 of docs/runs/2026-12-23-cpu-data-sweep.sh: Adam's step size falling linearly over the
# run (to 0 or to 1e-4), on the preset and on twice and three times the env steps at the same
# gradient steps, seeds 0 to 2, and three more seeds of twice the env steps; 15 runs at once on
# one GPU (docs/benchmarks.md, "Learner ablation").
# Usage: [LIMIT_S=560] bash docs/runs/2026-12-23-cpu-lr-sweep.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 25"
data2="--config.num-envs 64 --config.replay-ratio 0.125 --config.total-env-steps 128000 --config.buffer-size 100000 --config.epsilon-decay-steps 20000"
data3="--config.num-envs 96 --config.replay-ratio 0.0833333 --config.total-env-steps 192000 --config.buffer-size 150000 --config.epsilon-decay-steps 30000"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 0 1 2 --parallel 12 --out "$out/a" \
  --variant "preset-lr0=$common --config.learning-rate-end 0" \
  --variant "data2x-lr0=$common $data2 --config.learning-rate-end 0" \
  --variant "data2x-lr1e-4=$common $data2 --config.learning-rate-end 1e-4" \
  --variant "data3x-lr0=$common $data3 --config.learning-rate-end 0" &
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset cpu --seeds 3 4 5 --parallel 3 --out "$out/b" \
  --variant "data2x=$common $data2" &
wait
