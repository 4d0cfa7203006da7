#!/usr/bin/env bash
# The cpu preset's learner ablation of 2026-12-22 (docs/benchmarks.md, "Learner ablation"):
# every variant of one wave, seeds 0 and 1, 8 runs at once on one GPU.
# Usage: bash docs/runs/2026-12-22-ablation.sh WAVE OUT_DIR
set -euo pipefail
wave=$1 out=$2
common="--config.eval-every 25"
kin="$common --config.env.instrument kinematic"
fast="$kin --config.learning-rate 1e-3"
case $wave in
  1) variants=(
       "servo=$common"
       "kin=$kin"
       "lr1e-3=$fast"
       "lr1e-3-pool=$fast --config.network.global-pool"
       "pool=$kin --config.network.global-pool"
       "lr1e-3-shift2=$fast --config.augment-pad 2"
       "lr1e-3-image84=$fast --config.env.render.image-size 84"
       "lr1e-3-ratio0.5=$fast --config.replay-ratio 0.5"
       "lr1e-3-eps10k=$fast --config.epsilon-decay-steps 10000"
       "lr1e-3-target100=$fast --config.target-period 100"
       "lr1e-3-dueling=$fast --config.network.dueling"
       "lr1e-3-layernorm=$fast --config.network.layer-norm"
     ) ;;
  *) echo "unknown wave $wave" >&2; exit 2 ;;
esac
args=()
for v in "${variants[@]}"; do args+=(--variant "$v"); done
python3 -m train.ablation --preset cpu --seeds 0 1 --parallel "${PARALLEL:-8}" --out "$out" "${args[@]}"
