"""One training run of a preset on a compile cache folder, with the compilations it made and the
cache hits it had (docs/benchmarks.md, "Compilation"). Run it twice on one folder: the second is warm.

    JAX_PLATFORMS=cpu python3 docs/runs/2026-12-23-warm-small-programs.py tiny DIR MIN_COMPILE_SECONDS
"""

import json
import pathlib
import sys
import tempfile
import time

t0 = time.perf_counter()
from jax import monitoring  # noqa: E402

from mjx_peg import compile_cache  # noqa: E402

preset, cache, min_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
compile_cache.enable_compile_cache(cache, min_compile_seconds=min_s)
events = {"compiles": 0, "compile_s": 0.0, "hits": 0}


def on_duration(name, secs, **kw):
    if name == "/jax/core/compile/backend_compile_duration":
        events["compiles"] += 1
        events["compile_s"] += secs


def on_event(name, **kw):
    if name == "/jax/compilation_cache/cache_hits":
        events["hits"] += 1


monitoring.register_event_duration_secs_listener(on_duration)
monitoring.register_event_listener(on_event)
from train.config import PRESETS  # noqa: E402
from train.run import run_training  # noqa: E402

t1 = time.perf_counter()
result = run_training(PRESETS[preset], pathlib.Path(tempfile.mkdtemp()) / "run", progress=False)
print(
    json.dumps(
        {
            "import_s": round(t1 - t0, 2),
            "run_s": round(time.perf_counter() - t1, 2),
            **{k: round(v, 2) for k, v in events.items()},
        }
    )
)
