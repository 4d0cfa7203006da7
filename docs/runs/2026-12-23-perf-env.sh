# bench env on one GPU: this code (patches; per-geom windows) beside the landed env (6c066d6,
# unpacked in .old by `git archive 6c066d6 | tar -x -C .old`) and mjx.ray, in one device call.
# Assumes PYTHONPATH has this code (/tmp/proj) and the wheels (/tmp/site); raw JSON to $OUT.
nvidia-smi --query-gpu=name --format=csv,noheader
B="--steps 20 --repeats 2 --instrument kinematic"
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --target /tmp/old-proj ./.old
python3 -m mjx_peg.cli bench env --num-envs 4096 16384 65536 262144 $B --renderers pure-jax windowed \
  --json "$OUT/env-new.json" 2>&1 | grep -v warp
python3 -m mjx_peg.cli bench env --num-envs 16384 $B --renderers mjx.ray --json "$OUT/env-mjxray.json" 2>&1 | grep -v warp
(cd /tmp && PYTHONPATH="/tmp/old-proj:/tmp/site" python3 -m mjx_peg.cli bench env --num-envs 4096 16384 65536 262144 $B \
  --renderers pure-jax --json "$OUT/env-landed.json" 2>&1 | grep -v warp)
