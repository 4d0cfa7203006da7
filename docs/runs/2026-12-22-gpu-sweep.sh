#!/usr/bin/env bash
# The gpu preset's sweep of 2026-12-22 (docs/benchmarks.md, "GPU preset sweep"): the cpu
# preset's ablation winners (dueling head, 3-step returns, the auxiliary loss, DrQ's shift of
# 4, a success bonus of 100, epsilon over 100k env steps) on 4096 envs x 4 steps, at three
# replay ratios and two learning rates, against the preset as it was; 40 epochs (655k env
# steps), an evaluation of 1024 episodes every 4 epochs (65k env steps), several runs at once
# on one GPU (env steps to each target are exact; wall-clock is shared).
# Usage: [SEEDS="0 1"] [PARALLEL=6] [LIMIT_S=540] bash docs/runs/2026-12-22-gpu-sweep.sh OUT_DIR
set -euo pipefail
out=$1
common="--config.eval-every 4 --config.total-env-steps 655360 --config.stop-at-success 1.1"
new="$common --config.network.dueling --config.n-step 3 --config.aux-weight 1.0 --config.augment-pad 4"
new="$new --config.success-bonus 100 --config.epsilon-decay-steps 100000 --config.learning-starts 20000"
variants=(
  "new-r32-lr1e-3=$new --config.learning-rate 1e-3 --config.replay-ratio 0.03125"
  "new-r32-lr1e-3-kinematic=$new --config.learning-rate 1e-3 --config.replay-ratio 0.03125 --config.env.instrument kinematic"
  "new-r64-lr1e-3=$new --config.learning-rate 1e-3 --config.replay-ratio 0.015625"
  "new-r128-lr1e-3=$new --config.learning-rate 1e-3"
  "new-r32=$new --config.replay-ratio 0.03125"
)
args=()
for v in "${variants[@]}"; do args+=(--variant "$v"); done
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-540}" python3 -m train.ablation --preset gpu --seeds ${SEEDS:-0 1} \
  --parallel "${PARALLEL:-6}" --out "$out" --variant "preset=$common" "${args[@]}" || true
