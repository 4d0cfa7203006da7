#!/usr/bin/env bash
# The cpu preset's learner ablation of 2026-12-22 (docs/benchmarks.md, "Learner ablation"):
# every variant of one wave, seeds 0 and 1, 8 runs at once on one GPU (the preset is on the
# kinematic instrument; `servo` runs the servos).
# Usage: [SEEDS="0 1"] [PARALLEL=8] bash docs/runs/2026-12-22-ablation.sh WAVE OUT_DIR
set -euo pipefail
wave=$1 out=$2
common="--config.eval-every 25"
fast="$common --config.learning-rate 1e-3"
case $wave in
  1) variants=(
       "preset=$common"
       "servo=$common --config.env.instrument servo"
       "lr1e-3=$fast"
       "lr1e-3-shift2=$fast --config.augment-pad 2"
       "lr1e-3-eps10k=$fast --config.epsilon-decay-steps 10000"
       "lr1e-3-ratio-half=$fast --config.replay-ratio 0.5"
       "lr1e-3-layernorm=$fast --config.network.layer-norm"
       "lr1e-3-image84=$fast --config.env.render.image-size 84"
     ) ;;
  2) shift="$fast --config.augment-pad 2"
     variants=(
       "lr1e-3-shift2-192k=$shift --config.total-env-steps 192000"
       "lr1e-3-shift2-eps10k=$shift --config.epsilon-decay-steps 10000"
       "lr1e-3-shift2-eps10k-batch128=$shift --config.epsilon-decay-steps 10000 --config.batch-size 128"
       "lr1e-3-shift2-eps10k-dueling=$shift --config.epsilon-decay-steps 10000 --config.network.dueling"
       "lr1e-3-shift4-eps10k=$fast --config.augment-pad 4 --config.epsilon-decay-steps 10000"
     ) ;;
  3) shift="$fast --config.augment-pad 4 --config.epsilon-decay-steps 10000"
     variants=(
       "lr1e-3-shift4-eps10k-192k=$shift --config.total-env-steps 192000"
       "lr1e-3-shift4-eps10k-batch128-dueling-192k=$shift --config.batch-size 128 --config.network.dueling --config.total-env-steps 192000"
       "lr1e-3-shift4-eps10k-batch128-dueling=$shift --config.batch-size 128 --config.network.dueling"
       "lr1e-3-shift4-eps10k-bonus30=$shift --config.success-bonus 30"
       "lr1e-3-shift4-eps10k-nstep5=$shift --config.n-step 5"
     ) ;;
  4) best="$fast --config.augment-pad 4 --config.epsilon-decay-steps 10000 --config.network.dueling"
     variants=(
       "b128-bonus30-128k=$best --config.batch-size 128 --config.success-bonus 30 --config.total-env-steps 128000"
       "b128-bonus30=$best --config.batch-size 128 --config.success-bonus 30"
       "b128-ratio-half=$best --config.batch-size 128 --config.replay-ratio 0.5"
       "b64-bonus30=$best --config.success-bonus 30"
       "b128-bonus30-gamma98=$best --config.batch-size 128 --config.success-bonus 30 --config.gamma 0.98"
     ) ;;
  5) best="$fast --config.augment-pad 4 --config.epsilon-decay-steps 10000 --config.network.dueling"
     variants=(
       "b128-bonus100-128k=$best --config.batch-size 128 --config.success-bonus 100 --config.total-env-steps 128000"
       "b128-bonus100=$best --config.batch-size 128 --config.success-bonus 100"
       "b64-bonus100=$best --config.success-bonus 100"
       "b64-bonus100-32k=$best --config.success-bonus 100 --config.total-env-steps 32000"
       "b64-bonus30-angle1=$best --config.success-bonus 30 --config.angle-weight 1.0"
     ) ;;
  6) best="$fast --config.augment-pad 4 --config.epsilon-decay-steps 10000 --config.network.dueling"
     variants=(
       "b64-bonus300=$best --config.success-bonus 300"
       "b64-bonus100-48k=$best --config.success-bonus 100 --config.total-env-steps 48000"
       "b64-bonus100-32k-eps5k=$fast --config.augment-pad 4 --config.epsilon-decay-steps 5000 --config.network.dueling --config.success-bonus 100 --config.total-env-steps 32000"
       "b64-bonus100-32k-lr2e-3=$best --config.learning-rate 2e-3 --config.success-bonus 100 --config.total-env-steps 32000"
     ) ;;
  6b) variants=("b64-bonus100=$fast --config.augment-pad 4 --config.epsilon-decay-steps 10000 --config.network.dueling --config.success-bonus 100") ;;
  *) echo "unknown wave $wave" >&2; exit 2 ;;
esac
args=()
for v in "${variants[@]}"; do args+=(--variant "$v"); done
python3 -m train.ablation --preset cpu --seeds ${SEEDS:-0 1} --parallel "${PARALLEL:-8}" --out "$out" "${args[@]}"
