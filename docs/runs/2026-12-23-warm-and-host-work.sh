#!/usr/bin/env bash
# For one GPU call: this code against the code before today's host-side changes (1d89773:
# the evaluation compiled first, but episodes.csv row by row and only programs of 1 s or more
# in the compile cache), unpacked in .old by `git archive 1d89773 | tar -x -C .old`.
# `bench train --preset gpu-sample-rich --seed 1` cold then warm on a cache of its own, for each
# code in turns: the warm time to 95% (goal: 10 s) and the learning rate between evaluations.
# Assumes PYTHONPATH has this code (/tmp/proj) and the wheels (/tmp/site).
nvidia-smi --query-gpu=name --format=csv,noheader
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --target /tmp/old-proj ./.old
keep='seconds_to_target|env_steps_to_target|wall_seconds|compile_seconds|steady|env_only|deferred'
for run in cold warm; do
  MJX_PEG_COMPILE_CACHE=/tmp/cache-new python3 -m mjx_peg.cli bench train --preset gpu-sample-rich --seed 1 \
    --json-out "$OUT/new-$run.json" 2>&1 | grep -E "$keep"
  (cd /tmp && MJX_PEG_COMPILE_CACHE=/tmp/cache-old PYTHONPATH="/tmp/old-proj:/tmp/site" python3 -m mjx_peg.cli \
    bench train --preset gpu-sample-rich --seed 1 --json-out "$OUT/old-$run.json" 2>&1 | grep -E "$keep")
done
