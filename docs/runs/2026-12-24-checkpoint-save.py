"""`RunCheckpoints.save` of a 3.92 GiB state, three saves in a row (docs/benchmarks.md,
"Checkpoint saves"): seconds until `save` returns (the state may then be donated) and until the
checkpoint is on disk.

    python3 docs/runs/2026-12-24-checkpoint-save.py [DIR]
"""

import json
import pathlib
import sys
import tempfile
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
from train.checkpoint import RunCheckpoints

root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp())
state = {
    "frames": jnp.full((1_000_000, 64, 64), 7, jnp.uint8),  # a replay of 1M 64x64 frames
    "params": jnp.ones((50_000_000,), jnp.float32) * 0.5,
}
jax.block_until_ready(state)
gib = sum(leaf.nbytes for leaf in state.values()) / 2**30
checkpoints = RunCheckpoints(root / "run", keep=2)
results = []
for epoch in (1, 2, 3):
    tick = time.perf_counter()
    checkpoints.save(epoch, state)
    returned = time.perf_counter() - tick
    checkpoints.wait()
    results.append({"epoch": epoch, "returns_s": round(returned, 2), "on_disk_s": round(time.perf_counter() - tick, 2)})
checkpoints.close()
print(json.dumps({"device": jax.devices()[0].device_kind, "state_gib": round(gib, 2), "saves": results}))
