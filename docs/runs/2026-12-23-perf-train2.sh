#!/usr/bin/env bash
# The sample-rich gpu preset on one GPU: `bench train` cold, this code against the landed code
# (bbd57bb, unpacked in .old by `git archive bbd57bb | tar -x -C .old`) in turns; the shipped
# checkpoint's full run; a warm compile cache; more seeds; the learner with Triton GEMMs on
# and off. Assumes PYTHONPATH has this code (/tmp/proj) and the wheels (/tmp/site).
nvidia-smi --query-gpu=name --format=csv,noheader
export MJX_PEG_COMPILE_CACHE=off
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --target /tmp/old-proj ./.old
bench() { python3 -m mjx_peg.cli bench train --preset gpu "$@" 2>&1 | grep -v warp | tail -16; }
bench --seed 1 --json-out "$OUT/train-new-s1.json"
(cd /tmp && PYTHONPATH="/tmp/old-proj:/tmp/site" python3 -m mjx_peg.cli bench train --preset gpu --seed 1 \
  --json-out "$OUT/train-landed-s1.json" 2>&1 | grep -v warp | tail -16)
python3 -m mjx_peg.cli train --preset gpu --run-dir /tmp/ddqn-gpu 2>&1 | grep -v "Delay kernel" > "$OUT/train_output.txt"
tail -5 "$OUT/train_output.txt"
mkdir -p "$OUT/ddqn-gpu" && cp -r /tmp/ddqn-gpu/policy /tmp/ddqn-gpu/config.json /tmp/ddqn-gpu/eval.jsonl "$OUT/ddqn-gpu/"
gzip -c /tmp/ddqn-gpu/episodes.csv > "$OUT/ddqn-gpu/episodes.csv.gz"
for run in cold warm; do
  MJX_PEG_COMPILE_CACHE=/tmp/jax-cache bench --seed 1 --json-out "$OUT/train-new-s1-cache-$run.json"
done
for seed in 2 3; do bench --seed $seed --json-out "$OUT/train-new-s$seed.json"; done
python3 -m mjx_peg.cli bench learner --preset gpu --dtypes bfloat16 --conv-impls space_to_depth --json-out "$OUT/learner-triton-off.json" 2>&1 | grep "per gradient"
XLA_FLAGS=--xla_gpu_enable_triton_gemm=true python3 -m mjx_peg.cli bench learner --preset gpu --dtypes bfloat16 --conv-impls space_to_depth \
  --json-out "$OUT/learner-triton-on.json" 2>&1 | grep "per gradient"
