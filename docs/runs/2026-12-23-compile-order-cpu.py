"""When `Trainer.compile` has a preset's training programs ready, and its evaluation, on this
machine (docs/benchmarks.md, "Compilation"). The code is the one on PYTHONPATH.

    JAX_PLATFORMS=cpu python3 docs/runs/2026-12-23-compile-order-cpu.py cpu LABEL
"""

import sys
import time

start = time.perf_counter()
from train.config import PRESETS  # noqa: E402
from train.loop import Trainer  # noqa: E402

trainer = Trainer(PRESETS[sys.argv[1]])
built = time.perf_counter()
seconds = trainer.compile()
training_ready = time.perf_counter()
trainer.evaluator.pending[trainer.config.eval_envs].result()
evaluation_ready = time.perf_counter()
print(
    f"{sys.argv[2]}: setup {built - start:.1f} s, training programs ready after {training_ready - built:.1f} s, "
    f"evaluation after {evaluation_ready - built:.1f} s;",
    {name: round(value, 1) for name, value in seconds.items()},
)
