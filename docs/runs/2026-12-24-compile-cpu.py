"""A preset's four training programs compiled cold as `Trainer.compile` runs them (in threads),
the evaluation awaited; prints one JSON line of seconds. Run with the code to measure on
PYTHONPATH: `JAX_PLATFORMS=cpu MJX_PEG_COMPILE_CACHE=off python3 docs/runs/2026-12-24-compile-cpu.py cpu`.
"""

import json
import sys
import time

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
import train.loop
from train.config import PRESETS

trainer = train.loop.Trainer(PRESETS[sys.argv[1]])
start = time.perf_counter()
seconds = trainer.compile()
ready = time.perf_counter() - start
for future in trainer.evaluator.pending.values():
    future.result()
report = {"code": train.loop.__file__, "ready_s": ready, "all_s": time.perf_counter() - start, **seconds}
print(json.dumps({key: round(value, 1) if isinstance(value, float) else value for key, value in report.items()}))
