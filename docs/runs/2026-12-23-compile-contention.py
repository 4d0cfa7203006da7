"""Cold XLA compilation of the `gpu-sample-rich` preset's four training programs, with the
frames drawn by the Pallas kernel or by the pure-JAX renderer, either as `Trainer.compile` runs
them (in threads) or one at a time in a given order. Prints one JSON line of seconds.

    python3 docs/runs/2026-12-23-compile-contention.py pallas threads
    python3 docs/runs/2026-12-23-compile-contention.py pallas learn,collect,init,evaluate

Run each in a fresh process, without a compile cache (none is enabled here).
"""

import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
from train.config import PRESETS
from train.loop import Trainer

kernel, mode = sys.argv[1], sys.argv[2]
config = PRESETS["gpu-sample-rich"]
render = dataclasses.replace(config.env.render, kernel=kernel)
config = dataclasses.replace(config, env=dataclasses.replace(config.env, render=render))
trainer = Trainer(config)
report = {"device": jax.devices()[0].device_kind, "kernel": kernel, "mode": mode}
tick = time.perf_counter()
if mode == "threads":
    seconds = trainer.compile()
    report["ready_s"] = time.perf_counter() - tick
    for future in trainer.evaluator.pending.values():
        future.result()  # the evaluation's compile adds its seconds to `seconds` when done
    report["seconds"] = seconds
else:
    rng = jax.random.PRNGKey(config.seed)
    shapes = jax.eval_shape(trainer._init, rng)
    abstract = trainer.abstract_state(shapes)
    epsilon = jax.ShapeDtypeStruct((), jnp.float32)
    lowerers = {
        "collect": lambda: trainer._jit_half(trainer._collect_fn, shapes).lower(abstract),
        "init": lambda: trainer._jit_init(shapes).lower(rng),
        "learn": lambda: trainer._jit_half(trainer._learn_fn, shapes).lower(abstract),
        "evaluate": lambda: trainer.evaluator.jitted(config.eval_envs).lower(abstract.learner.params, rng, epsilon),
    }
    lowered = {name: lowerers[name]() for name in mode.split(",")}
    report["lower_s"] = time.perf_counter() - tick
    report["seconds"] = {}
    for name, program in lowered.items():
        start = time.perf_counter()
        program.compile()
        report["seconds"][name] = time.perf_counter() - start
print(json.dumps(report), flush=True)
