"""Where the training programs' cold compile time goes, on one device (docs/benchmarks.md,
"Compilation"): the Trainer's four programs for a config, traced and lowered, then compiled one
at a time (not in threads), each with its kernel count, and then run (an epoch's two halves
three times, the evaluation twice) to see what the compile flags cost at run time.

    python3 docs/runs/2026-12-23-compile-probe.py NAME [gpu|small|tiny] [--compile-only] > NAME.json

XLA_FLAGS (set by the caller) is recorded beside the figures.
"""

import dataclasses
import json
import os
import re
import sys
import time

start = time.perf_counter()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from train.config import PRESETS, NetworkConfig  # noqa: E402
from train.loop import Trainer  # noqa: E402

SMALL = dataclasses.replace(
    PRESETS["gpu"],
    network=NetworkConfig(conv_features=(16, 32), conv_kernels=(8, 4), conv_strides=(4, 2), hidden=256, dueling=True),
    target_update="polyak",
    polyak_tau=0.005,
    learning_rate_end=0.0,
    batch_size=256,
    replay_ratio=1 / 512,
    total_env_steps=6_553_600,
    epsilon_decay_steps=1_000_000,
)


def timed(fn):
    tick = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - tick


def main():
    name, which = sys.argv[1], sys.argv[2]
    config = {"gpu": PRESETS["gpu"], "small": SMALL, "tiny": PRESETS["tiny"]}[which]
    report = {
        "name": name,
        "config": which,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "device": jax.devices()[0].device_kind,
        "import_s": time.perf_counter() - start,
    }
    trainer, report["trainer_s"] = timed(lambda: Trainer(config))
    rng = jax.random.PRNGKey(0)
    shapes, report["eval_shape_s"] = timed(lambda: jax.eval_shape(trainer._init, rng))
    abstract = trainer.abstract_state(shapes)
    epsilon = jax.ShapeDtypeStruct((), jnp.float32)
    programs = {
        "collect": lambda: trainer._jit_half(trainer._collect_fn, shapes).lower(abstract),
        "learn": lambda: trainer._jit_half(trainer._learn_fn, shapes).lower(abstract),
        "init": lambda: trainer._jit_init(shapes).lower(rng),
        "evaluate": lambda: trainer.evaluator.jitted(config.eval_envs).lower(abstract.learner.params, rng, epsilon),
    }
    compiled = {}
    for program, lower in programs.items():
        lowered, lower_s = timed(lower)
        exe, compile_s = timed(lowered.compile)
        text = exe.as_text()
        compiled[program] = exe
        report[program] = {
            "lower_s": round(lower_s, 2),
            "compile_s": round(compile_s, 2),
            "fusions": len(re.findall(r"= \S+ fusion\(", text)),
            "custom_calls": len(re.findall(r"custom-call\(", text)),
        }
        print(program, report[program], file=sys.stderr, flush=True)
    report["ready_s"] = time.perf_counter() - start
    print(json.dumps(report), flush=True)  # the compile figures, should the run below fail
    if "--compile-only" in sys.argv:
        return
    state, report["run_init_s"] = timed(lambda: jax.block_until_ready(compiled["init"](rng)))
    epochs = []
    for _ in range(3):
        tick = time.perf_counter()
        state, _ = compiled["collect"](state)
        jax.block_until_ready(state)
        collect_s = time.perf_counter() - tick
        state, _ = compiled["learn"](state)
        jax.block_until_ready(state)
        learn_s = time.perf_counter() - tick - collect_s
        epochs.append({"collect_ms": round(collect_s * 1e3, 2), "learn_ms": round(learn_s * 1e3, 2)})
    report["epochs"] = epochs
    evals = []
    for seed in (1, 2):
        key = jax.random.PRNGKey(seed)
        tick = time.perf_counter()
        jax.block_until_ready(compiled["evaluate"](state.learner.params, key, jnp.float32(0)))
        evals.append(round(time.perf_counter() - tick, 3))
    report["evaluate_s"] = evals
    print(json.dumps(report))


main()
