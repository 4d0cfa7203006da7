"""Where the trainer's construction goes, cold: the wall time of `Trainer(config)` for a preset
(its env's first), and every XLA compilation JAX runs meanwhile (JAX's own compile log: the
program's name and its seconds), as one JSON line.

    MJX_PEG_COMPILE_CACHE=off python3 docs/runs/2026-12-24-trainer-build.py [PRESET]

On a GPU host `run_training`'s timeline puts the trainer built at 2.5 s, against 1.3 s on the
2-core CPU; this says which eager or jitted programs compile in that time.
"""

import json
import logging
import re
import sys
import time

started = time.perf_counter()
import jax  # noqa: E402

import mjx_peg  # noqa: E402, F401  (mjx-peg's XLA flags, before JAX starts)
from train.config import PRESETS  # noqa: E402
from train.loop import Trainer  # noqa: E402

imported = time.perf_counter()
compiles: list[tuple[str, float]] = []
finished = re.compile(r"Finished XLA compilation of (.+) in ([0-9.e-]+) sec")


class CompileLog(logging.Handler):
    def emit(self, record):
        match = finished.search(record.getMessage())
        if match:
            compiles.append((match.group(1), float(match.group(2))))


logging.getLogger("jax").addHandler(CompileLog())
jax.config.update("jax_log_compiles", True)
config = PRESETS[sys.argv[1] if len(sys.argv) > 1 else "gpu-sample-rich"]
tick = time.perf_counter()
Trainer(config)
trainer_built = time.perf_counter()
print(
    json.dumps(
        {
            "device": jax.devices()[0].device_kind,
            "imports_s": round(imported - started, 3),
            "trainer_s": round(trainer_built - tick, 3),
            "compile_s": round(sum(seconds for _, seconds in compiles), 3),
            "compiles": [(name, round(seconds, 3)) for name, seconds in compiles],
        }
    )
)
