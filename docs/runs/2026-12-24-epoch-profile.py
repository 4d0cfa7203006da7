"""Where a training epoch's GPU time goes: the `gpu-sample-rich` preset's collect and learn
programs under `jax.profiler`, each kernel's time summed by the XLA instruction that launched it
and named by the JAX operation it came from. Prints one JSON line.

    python3 docs/runs/2026-12-24-epoch-profile.py pallas 5 [PRESET | VARIANT]

VARIANT: one of docs/runs/2026-12-24-low-replay.py's (the `gpu-sample-rich` preset at a lower
replay ratio, such as r32g16). Times the given number of epochs sent back to back after three
untimed ones (past `learning_starts`), then traces as many under the profiler, then times
four evaluations of `eval_envs` episodes, results on the host (the first waits for its
program).
"""

import collections
import dataclasses
import glob
import importlib.util
import json
import pathlib
import re
import sys
import tempfile
import time

import jax

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
from train.config import PRESETS
from train.loop import Trainer

kernel, epochs = sys.argv[1], int(sys.argv[2])
name = sys.argv[3] if len(sys.argv) > 3 else "gpu-sample-rich"
if name in PRESETS:
    config = PRESETS[name]
else:
    path = pathlib.Path(__file__).with_name("2026-12-24-low-replay.py")
    spec = importlib.util.spec_from_file_location("low_replay", path)
    low_replay = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(low_replay)
    config = low_replay.variant(name, seed=0)
render = dataclasses.replace(config.env.render, kernel=kernel)
config = dataclasses.replace(config, env=dataclasses.replace(config.env, render=render))
trainer = Trainer(config)
trainer.compile()
ts = trainer.init()
for _ in range(3):
    ts, log = trainer.epoch(ts)
jax.block_until_ready(ts)
assert bool(log.learning), "the traced epochs should take gradient steps"

tick = time.perf_counter()
for _ in range(epochs):
    ts, log = trainer.epoch(ts)
jax.block_until_ready(ts)
unprofiled_s = time.perf_counter() - tick

directory = tempfile.mkdtemp()
jax.profiler.start_trace(directory)
tick = time.perf_counter()
for _ in range(epochs):
    ts, log = trainer.epoch(ts)
jax.block_until_ready(ts)
wall_s = time.perf_counter() - tick
jax.profiler.stop_trace()
evaluation_ms = []
for seed in range(4):  # the first waits for the evaluation's program
    tick = time.perf_counter()
    trainer.to_host(trainer.evaluate(ts.learner.params, seed=seed))
    evaluation_ms.append(1e3 * (time.perf_counter() - tick))


def op_names(compiled) -> dict[str, str]:
    """Instruction name -> the JAX operation it came from (the HLO's `op_name` metadata)."""
    names = {}
    for match in re.finditer(r"%?([\w.\-]+) = [^\n]*?op_name=\"([^\"]+)\"", compiled.as_text()):
        names[match.group(1)] = match.group(2)
    return names


programs = {"collect": trainer._collect, "learn": trainer._learn_half}
sources = {name: op_names(compiled) for name, compiled in programs.items()}
(path,) = glob.glob(f"{directory}/**/*.xplane.pb", recursive=True)
profile = jax.profiler.ProfileData.from_file(path)
totals = collections.defaultdict(float)
counts = collections.Counter()
modules = collections.defaultdict(float)
for plane in profile.planes:
    if not plane.name.startswith("/device:GPU"):
        continue
    for line in plane.lines:
        if not line.name.startswith("Stream"):
            continue
        for event in line.events:
            stats = dict(event.stats)
            module = str(stats.get("hlo_module", "?"))
            op = str(stats.get("hlo_op", event.name))
            totals[(module, op)] += event.duration_ns / 1e3
            counts[(module, op)] += 1
            modules[module] += event.duration_ns / 1e3


def source_of(module: str, op: str) -> str:
    for name, names in sources.items():
        if name in module and op in names:
            return names[op]
    return ""


top = sorted(totals.items(), key=lambda item: -item[1])[:15]
report = {
    "device": jax.devices()[0].device_kind,
    "kernel": kernel,
    "config": name,
    "epochs": epochs,
    "env_steps_per_epoch": config.steps_per_epoch,
    "gradient_steps_per_epoch": config.updates_per_epoch,
    "wall_ms_per_epoch": 1e3 * unprofiled_s / epochs,
    "wall_ms_per_epoch_profiled": 1e3 * wall_s / epochs,
    "evaluation_ms": evaluation_ms,
    "gpu_us_per_epoch_by_module": {m: us / epochs for m, us in sorted(modules.items(), key=lambda x: -x[1])},
    "kernels_per_epoch_by_module": {m: sum(c for (mm, _), c in counts.items() if mm == m) / epochs for m in modules},
    "top": [
        {
            "module": m,
            "op": op,
            "us_per_epoch": us / epochs,
            "launches": counts[(m, op)] / epochs,
            "source": source_of(m, op)[-160:],
        }
        for (m, op), us in top
    ],
}
print(json.dumps(report), flush=True)
