"""Seconds to trace and lower each of a preset's four training programs (no XLA compilation),
and each lowered module's size in thousands of characters; one JSON line. Run with the code to
measure on PYTHONPATH: `JAX_PLATFORMS=cpu python3 docs/runs/2026-12-24-trace-time.py gpu-sample-rich`.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
from train.config import PRESETS
from train.loop import Trainer

config = PRESETS[sys.argv[1]]
trainer = Trainer(config)
rng = jax.random.PRNGKey(0)
out = {}
tick = time.perf_counter()
shapes = jax.eval_shape(trainer._init, rng)
abstract = trainer.abstract_state(shapes)
out["eval_shape"] = time.perf_counter() - tick
epsilon = jax.ShapeDtypeStruct((), jnp.float32)
lowerers = {
    "evaluate": lambda: trainer.evaluator.jitted(config.eval_envs).lower(abstract.learner.params, rng, epsilon),
    "collect": lambda: trainer._jit_half(trainer._collect_fn, shapes).lower(abstract),
    "init": lambda: trainer._jit_init(shapes).lower(rng),
    "learn": lambda: trainer._jit_half(trainer._learn_fn, shapes).lower(abstract),
}
for name, lower in lowerers.items():
    tick = time.perf_counter()
    lowered = lower()
    out[name] = time.perf_counter() - tick
    out[name + "_kchars"] = len(lowered.as_text()) // 1000
out["total"] = sum(value for key, value in out.items() if not key.endswith("kchars"))
print(json.dumps({key: round(value, 2) for key, value in out.items()}))
