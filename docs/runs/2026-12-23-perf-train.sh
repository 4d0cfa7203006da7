# bench train --preset gpu on one GPU, cold (no compile cache): this code, then the landed code
# (6c066d6, unpacked in .old by `git archive 6c066d6 | tar -x -C .old`), one after the other
# in one device call. Assumes PYTHONPATH has this code (/tmp/proj) and the wheels (/tmp/site).
nvidia-smi --query-gpu=name --format=csv,noheader
export MJX_PEG_COMPILE_CACHE=off
python3 -m pip install -q --no-index --no-deps --no-build-isolation --no-compile --target /tmp/old-proj ./.old
python3 -m mjx_peg.cli bench train --preset gpu --seed 1 --json-out "$OUT/train-new.json" 2>&1 | grep -v warp | tail -18
(cd /tmp && PYTHONPATH="/tmp/old-proj:/tmp/site" python3 -m mjx_peg.cli bench train --preset gpu --seed 1 \
  --json-out "$OUT/train-landed.json" 2>&1 | grep -v warp | tail -18)
