#!/usr/bin/env bash
# The sample-rich sweep's best (1024 x 32 gradient steps an epoch, 2026-12-23-sample-rich-sweep.sh)
# again on another seed, beside changes that might steady it: twice the batch at half the
# steps, half the step size, a slower Polyak target, twice the steps, epsilon over 500k env
# steps, and bfloat16 with space-to-depth convolutions (the fast learner); an evaluation of
# 1024 episodes every 10 epochs (163,840 env steps); several runs at once on one GPU.
# Usage: [SEEDS="1"] [PARALLEL=7] [LIMIT_S=420] bash docs/runs/2026-12-23-sample-rich-sweep2.sh OUT_DIR
set -euo pipefail
out=$1
small="--config.network.conv-features 16 32 --config.network.conv-kernels 8 4 --config.network.conv-strides 4 2"
small="$small --config.network.hidden 256 --config.target-update polyak --config.learning-rate-end 0.0"
small="$small --config.stop-at-success 1.1 --config.checkpoint-every 1000 --config.eval-every 10 --config.batch-size 1024"
f32="--config.network.dtype float32 --config.network.conv-impl direct"
long="$small --config.total-env-steps 6553600 --config.epsilon-decay-steps 1000000 --config.replay-ratio 0.001953125"
base="--config.learning-rate 1e-3 --config.polyak-tau 0.005"
variants=(
  "s1024x32=$long $base $f32"
  "s2048x16=$small $base $f32 --config.total-env-steps 6553600 --config.epsilon-decay-steps 1000000 --config.replay-ratio 0.0009765625 --config.batch-size 2048"
  "s1024x32lr5e-4=$long $f32 --config.learning-rate 5e-4 --config.polyak-tau 0.005"
  "s1024x32tau2e-3=$long $f32 --config.learning-rate 1e-3 --config.polyak-tau 0.002"
  "s1024x64=$small $base $f32 --config.total-env-steps 3276800 --config.epsilon-decay-steps 500000 --config.replay-ratio 0.00390625"
  "s1024x32eps5e5=$small $base $f32 --config.total-env-steps 6553600 --config.epsilon-decay-steps 500000 --config.replay-ratio 0.001953125"
  "s1024x32bf16=$long $base --config.network.dtype bfloat16 --config.network.conv-impl space_to_depth"
)
args=()
for v in "${variants[@]}"; do args+=(--variant "$v"); done
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-420}" python3 -m train.ablation --preset gpu --seeds ${SEEDS:-1} \
  --parallel "${PARALLEL:-7}" --out "$out" "${args[@]}" || true
