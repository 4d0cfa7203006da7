"""A preset's collect and learn lowered (and, with COMPILE=1, compiled) under the PRNG that
JAX_DEFAULT_PRNG_IMPL names: the modules' lines and the seconds, one JSON line.

    COMPILE=1 JAX_DEFAULT_PRNG_IMPL=rbg JAX_PLATFORMS=cpu python3 docs/runs/2026-12-25-prng-probe.py gpu-fast xla
"""

import dataclasses
import json
import os
import sys
import time

import jax

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
from train.config import PRESETS
from train.loop import Trainer

config = PRESETS[sys.argv[1]]
if len(sys.argv) > 2:
    render = dataclasses.replace(config.env.render, kernel=sys.argv[2])
    config = dataclasses.replace(config, env=dataclasses.replace(config.env, render=render))
trainer = Trainer(config)
rng = jax.random.PRNGKey(config.seed)
shapes = jax.eval_shape(trainer._init, rng)
abstract = trainer.abstract_state(shapes)
report = {"impl": jax.config.jax_default_prng_impl}
for name, half in (("collect", trainer._collect_fn), ("learn", trainer._learn_fn)):
    tick = time.perf_counter()
    lowered = trainer._jit_half(half, shapes).lower(abstract)
    report[f"{name}_lower"] = round(time.perf_counter() - tick, 2)
    report[f"{name}_lines"] = lowered.as_text().count("\n")
    if os.environ.get("COMPILE"):
        tick = time.perf_counter()
        lowered.compile()
        report[f"{name}_compile"] = round(time.perf_counter() - tick, 2)
print(json.dumps(report))
