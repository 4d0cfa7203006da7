#!/usr/bin/env bash
# The gpu-sample-rich preset alone under XLA's default flags: `bench train` seeds 1 and 2 beside
# the `gpu` preset (seed 1) in the same call; its full `mjx-peg train` run (the checkpoint,
# tarred); then TreeKinematics (this code with 2f18a9b re-applied, unpacked in .tk) against
# this code: `bench train --preset gpu-sample-rich --seed 1` and `bench env`.
# Assumes PYTHONPATH has this code (/tmp/proj) and the wheels (/tmp/site).
nvidia-smi --query-gpu=name --format=csv,noheader
export MJX_PEG_COMPILE_CACHE=off
bench() { python3 -m mjx_peg.cli bench train "$@" 2>&1 | grep -v warp | tail -14; }
bench --preset gpu-sample-rich --seed 1 --json-out "$OUT/sr-s1.json"
bench --preset gpu-sample-rich --seed 2 --json-out "$OUT/sr-s2.json"
bench --preset gpu --seed 1 --json-out "$OUT/gpu-s1.json"
python3 -m mjx_peg.cli train --preset gpu-sample-rich --run-dir /tmp/ddqn-sr 2>&1 \
  | grep -v "Delay kernel" > "$OUT/train_output.txt"
tail -6 "$OUT/train_output.txt"
(cd /tmp && tar -czf "$OUT/ddqn-sr.tgz" --exclude=checkpoints ddqn-sr)
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --target /tmp/tk-proj ./.tk
tk() { (cd /tmp && PYTHONPATH="/tmp/tk-proj:/tmp/site" python3 -m mjx_peg.cli "$@" 2>&1 | grep -v warp | tail -14); }
tk bench train --preset gpu-sample-rich --seed 1 --json-out "$OUT/sr-s1-tk.json"
envb="--num-envs 4096 16384 65536 --steps 20 --repeats 2 --instrument kinematic --renderers pure-jax"
python3 -m mjx_peg.cli bench env $envb --json "$OUT/env.json" 2>&1 | grep -v warp | tail -8
tk bench env $envb --json "$OUT/env-tk.json"
