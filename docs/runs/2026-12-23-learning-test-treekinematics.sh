#!/usr/bin/env bash
# The CI learning test's PIECES_CONFIG (tests/test_train.py), seeds 0 to 4, this code against
# TreeKinematics (this code with 2f18a9b applied again, unpacked in .tk:
#   git worktree add /tmp/tk HEAD && (cd /tmp/tk && git revert --no-edit 0b1cb94) &&
#   mkdir .tk && git -C /tmp/tk archive HEAD | tar -x -C .tk), one run after the other.
#     bash docs/runs/2026-12-23-learning-test-treekinematics.sh OUT   # then OUT/*/log.txt
set -e
out=$(realpath "${1:?OUT}"); mkdir -p "$out"; root=$(pwd)
python3 - "$out" <<'PY'
import dataclasses, json, pathlib, sys
sys.path.insert(0, ".")
from tests.test_train import LEARNING_JOB, PIECES_CONFIG
from train.checkpoint import config_to_dict
out = pathlib.Path(sys.argv[1]); (out / "job.py").write_text(LEARNING_JOB)
for seed in range(5):
    config = config_to_dict(dataclasses.replace(PIECES_CONFIG, seed=seed))
    (out / f"seed{seed}.json").write_text(json.dumps(config))
PY
for seed in 0 1 2 3 4; do
  for code in this-code treekinematics; do
    src=$root; [ $code = treekinematics ] && src=$root/.tk
    run=$out/$code-seed$seed; mkdir -p "$run"
    (cd /tmp && JAX_PLATFORMS=cpu PYTHONPATH=$src python3 "$out/job.py" "$(cat "$out/seed$seed.json")" "$run" > "$run/log.txt" 2>&1)
    echo "$code seed $seed: $(grep ^RESULT "$run/log.txt" | cut -c1-200)"
  done
done
