#!/usr/bin/env bash
# The compile probe (2026-12-23-compile-probe.py) under XLA's default flags and two that cut
# GPU autotuning, for the sample-rich config; then `bench learner` on the cpu preset's network
# at batch 256 (the sweep's learner). Writes $OUT/probe-*.json and $OUT/learner.json.
# Assumes PYTHONPATH has this code and the wheels.
nvidia-smi --query-gpu=name --format=csv,noheader
export MJX_PEG_COMPILE_CACHE=off
probe=docs/runs/2026-12-23-compile-probe.py
XLA_FLAGS="" python3 $probe default small 2>/dev/null | tail -1 | tee "$OUT/probe-default.json"
XLA_FLAGS="--xla_gpu_autotune_level=0" python3 $probe autotune0 small 2>/dev/null | tail -1 | tee "$OUT/probe-autotune0.json"
XLA_FLAGS="--xla_gpu_enable_triton_gemm=false" python3 $probe notriton small 2>/dev/null | tail -1 | tee "$OUT/probe-notriton.json"
python3 -m mjx_peg.cli bench learner --preset cpu --batch-size 256 --dtypes float32 bfloat16 \
  --conv-impls direct space_to_depth --json-out "$OUT/learner.json" 2>&1 | grep -v warp | tail -8
