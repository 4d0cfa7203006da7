#!/usr/bin/env bash
# Sample-rich learners on the gpu preset's 4096 envs x 4 steps (docs/benchmarks.md, "GPU preset
# sweep"): the cpu preset's network ((16, 32), kernels 8, 4, strides 4, 2, 256 units, float32)
# and its Polyak target (tau 0.005) with Adam 1e-3 falling to 0, at a few batch sizes and far
# fewer gradient steps per env step than the preset's 512 of 1024 an epoch; about 13k gradient
# steps a run (6.4k for 16 an epoch), epsilon over the first 15% of the env steps, an
# evaluation of 1024 episodes every 20 epochs (327,680 env steps; 10 for 64 an epoch), the
# preset as it is beside them; several runs at once on one GPU (env steps to each target are
# exact; wall-clock is shared).
# Usage: [SEEDS="0"] [PARALLEL=7] [LIMIT_S=560] bash docs/runs/2026-12-23-sample-rich-sweep.sh OUT_DIR
set -euo pipefail
out=$1
small="--config.network.conv-features 16 32 --config.network.conv-kernels 8 4 --config.network.conv-strides 4 2"
small="$small --config.network.hidden 256 --config.network.dtype float32 --config.network.conv-impl direct"
small="$small --config.target-update polyak --config.polyak-tau 0.005 --config.learning-rate 1e-3"
small="$small --config.learning-rate-end 0.0 --config.stop-at-success 1.1 --config.checkpoint-every 1000"
long="$small --config.total-env-steps 6553600 --config.epsilon-decay-steps 1000000 --config.eval-every 20"
variants=(
  "s256x32=$long --config.batch-size 256 --config.replay-ratio 0.001953125"
  "s256x64=$small --config.total-env-steps 3276800 --config.epsilon-decay-steps 500000 --config.eval-every 10 --config.batch-size 256 --config.replay-ratio 0.00390625"
  "s1024x32=$long --config.batch-size 1024 --config.replay-ratio 0.001953125"
  "s128x32=$long --config.batch-size 128 --config.replay-ratio 0.001953125"
  "s512x16=$long --config.batch-size 512 --config.replay-ratio 0.0009765625"
  "s256x32buf1m=$long --config.batch-size 256 --config.replay-ratio 0.001953125 --config.buffer-size 1000000"
)
args=()
for v in "${variants[@]}"; do args+=(--variant "$v"); done
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # several processes share the GPU
timeout "${LIMIT_S:-560}" python3 -m train.ablation --preset gpu --seeds ${SEEDS:-0} \
  --parallel "${PARALLEL:-7}" --out "$out" --variant "preset=--config.eval-every 4 --config.checkpoint-every 1000" "${args[@]}" || true
