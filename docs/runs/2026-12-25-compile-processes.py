"""Cold XLA compilation of a preset's training programs in threads of one process (as
`Trainer.compile` runs them) against one process per program, started at once, each handing its
compiled executable to the others as bytes (`jax.experimental.serialize_executable`).

    T0=$(date +%s.%N) python3 docs/runs/2026-12-25-compile-processes.py gpu-fast threads
    T0=$(date +%s.%N) python3 docs/runs/2026-12-25-compile-processes.py gpu-fast one:learn DIR
    T0=$(date +%s.%N) python3 docs/runs/2026-12-25-compile-processes.py gpu-fast load:learn DIR

`one:NAME` traces and compiles NAME alone and writes its executable to DIR/NAME.bin; `load:NAME`
traces NAME and loads DIR/NAME.bin instead of compiling it. Every time printed is seconds since
T0 (the launch), one JSON line per process. Run without a compile cache.
"""

import json
import os
import pickle
import sys
import time

T0 = float(os.environ.get("T0", time.time()))


def since():
    return round(time.time() - T0, 3)


report = {"mode": sys.argv[2], "started": since()}
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax.experimental import serialize_executable  # noqa: E402

import mjx_peg  # noqa: E402,F401  (mjx-peg's XLA flags, before JAX starts)
from train.config import PRESETS  # noqa: E402
from train.loop import Trainer  # noqa: E402

report["imported"] = since()
preset, mode = sys.argv[1], sys.argv[2]
folder = sys.argv[3] if len(sys.argv) > 3 else None
config = PRESETS[preset]
trainer = Trainer(config)
report["device"] = jax.devices()[0].device_kind
report["trainer"] = since()


def lowerers():
    rng = jax.random.PRNGKey(config.seed)
    shapes = jax.eval_shape(trainer._init, rng)
    abstract = trainer.abstract_state(shapes)
    epsilon = jax.ShapeDtypeStruct((), jnp.float32)
    return {
        "collect": lambda: trainer._jit_half(trainer._collect_fn, shapes).lower(abstract),
        "init": lambda: trainer._jit_init(shapes).lower(rng),
        "learn": lambda: trainer._jit_half(trainer._learn_fn, shapes).lower(abstract),
        "evaluate": lambda: trainer.evaluator.jitted(config.eval_envs).lower(abstract.learner.params, rng, epsilon),
    }


if mode == "threads":
    trainer.compile()
    report["ready"] = since()
    for future in trainer.evaluator.pending.values():
        future.result()
    if trainer._learn_pending is not None:
        trainer._learn_pending.result()
    report["all"] = since()
    offset = time.time() - T0 - time.perf_counter()  # perf_counter's reading to seconds since T0
    timeline = trainer.compile_timeline.items()
    report["timeline"] = {
        name: [round(traced + offset, 3), round(done + offset, 3)] for name, (traced, done) in timeline
    }
else:
    kind, name = mode.split(":")
    lowered = lowerers()[name]()
    report["traced"] = since()
    path = os.path.join(folder, f"{name}.bin")
    if kind == "one":
        compiled = lowered.compile()
        report["compiled"] = since()
        payload, _, _ = serialize_executable.serialize(compiled)
        with open(path + ".tmp", "wb") as f:
            pickle.dump(payload, f)
        os.replace(path + ".tmp", path)
        report["written"] = since()
        report["bytes"] = os.path.getsize(path)
    else:
        while not os.path.exists(path):
            time.sleep(0.01)
        report["found"] = since()
        with open(path, "rb") as f:
            payload = pickle.load(f)
        compiled = serialize_executable.deserialize_and_load(payload, lowered.in_tree, lowered.out_tree)
        report["loaded"] = since()
print(json.dumps(report), flush=True)
