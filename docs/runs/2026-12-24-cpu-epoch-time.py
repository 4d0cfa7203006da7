"""The cpu preset's epoch on the CPU, each half timed alone (blocking after each): collect,
learn, and the epoch as the loop sends it (`Trainer.epoch`, blocking at its end); then EPOCHS
epochs sent as the training loop sends them ("pipelined": each sent before the host reads the
log of the one before), per epoch. Run it once
per code, in turns (PYTHONPATH to an unpack of each commit); prints one JSON line of medians.

    python3 docs/runs/2026-12-24-cpu-epoch-time.py [EPOCHS]
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("MJX_PEG_COMPILE_CACHE", "off")

import jax
import numpy as np

from train.config import PRESETS
from train.loop import Trainer


def main() -> None:
    epochs = int(sys.argv[1]) if len(sys.argv) > 1 else 12
    config = PRESETS["cpu"]
    trainer = Trainer(config)
    ts = trainer.init()
    while True:
        ts, log = trainer.epoch(ts)
        if bool(log.learning):
            break
    jax.block_until_ready(ts)
    learn = trainer._learn_half
    times = {"collect": [], "learn": [], "epoch": []}
    for _ in range(epochs):
        tick = time.perf_counter()
        ts, _ = trainer._collect(ts)
        jax.block_until_ready(ts)
        middle = time.perf_counter()
        ts, _ = learn(ts)
        jax.block_until_ready(ts)
        end = time.perf_counter()
        ts, log = trainer.epoch(ts)
        jax.block_until_ready(ts)
        times["collect"].append(middle - tick)
        times["learn"].append(end - middle)
        times["epoch"].append(time.perf_counter() - end)
    log = None
    tick = time.perf_counter()
    for _ in range(epochs):
        ts, following = trainer.epoch(ts)
        if log is not None:
            float(jax.device_get(log.metrics.loss))
        log = following
    jax.block_until_ready((ts, log))
    pipelined = (time.perf_counter() - tick) / epochs
    medians = {k: round(1e3 * float(np.median(v)), 1) for k, v in times.items()}
    print(json.dumps({"pipelined": round(1e3 * pipelined, 1), **medians}))


if __name__ == "__main__":
    main()
