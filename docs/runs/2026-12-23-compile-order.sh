#!/usr/bin/env bash
# The evaluation's program compiled first on a GPU (this code) against last (the landed code,
# 906399c, unpacked in .old by `git archive 906399c | tar -x -C .old`), `bench train --preset
# gpu-sample-rich`, cold; then XLA's parallel LLVM compilation (two flag settings, seeds 1 and
# 2: does it still learn?), a warm compile cache, and the gpu preset.
# Assumes PYTHONPATH has this code (/tmp/proj) and the wheels (/tmp/site).
nvidia-smi --query-gpu=name --format=csv,noheader
export MJX_PEG_COMPILE_CACHE=off
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --target /tmp/old-proj ./.old
keep='seconds_to_target|env_steps_to_target|final_success|wall_seconds|compile_seconds|steady|env_only'
bench() { python3 -m mjx_peg.cli bench train "$@" 2>&1 | grep -E "$keep"; }
(cd /tmp && PYTHONPATH="/tmp/old-proj:/tmp/site" python3 -m mjx_peg.cli bench train --preset gpu-sample-rich \
  --seed 1 --json-out "$OUT/landed-sr-s1.json" 2>&1 | grep -E "$keep")
bench --preset gpu-sample-rich --seed 1 --json-out "$OUT/new-sr-s1.json"
LLVM=--xla_gpu_enable_llvm_module_compilation_parallelism=true
XLA_FLAGS=$LLVM bench --preset gpu-sample-rich --seed 1 --json-out "$OUT/llvm-sr-s1.json"
XLA_FLAGS="$LLVM --xla_gpu_force_compilation_parallelism=8" bench --preset gpu-sample-rich --seed 1 \
  --json-out "$OUT/llvm8-sr-s1.json"
XLA_FLAGS=$LLVM bench --preset gpu-sample-rich --seed 2 --json-out "$OUT/llvm-sr-s2.json"
for run in cold warm; do
  MJX_PEG_COMPILE_CACHE=/tmp/jax-cache bench --preset gpu-sample-rich --seed 1 --json-out "$OUT/new-sr-s1-cache-$run.json"
done
bench --preset gpu --seed 1 --json-out "$OUT/new-gpu-s1.json"
