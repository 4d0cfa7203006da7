"""Goal 3 of [perf]: what holds the host while it sends an epoch (`Trainer.epoch`).

Trains VARIANT (docs/runs/2026-12-24-low-replay.py's, default r32g16) for a few warm-up
epochs, then times, 10 times each (medians, ms):
- "collect send": dispatching the collect program, the devices idle before it;
- "collect device": until its results are ready;
- "learn send, collect done": dispatching the learn program once collect has finished;
- "learn send, collect running": dispatching learn right after collect's dispatch (what the
  loop does): if this waits for collect, the learn program holds the host until collect ends;
- "epoch device": both, until ready;
- "gradient steps send, collect running": as the one before, with `Trainer.learn` jitted alone
  (no `lax.cond` on whether the epoch learns) in learn's place.

    python3 docs/runs/2026-12-24-send-split.py [VARIANT]
"""

from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import sys
import time

os.environ.setdefault("MJX_PEG_COMPILE_CACHE", "off")

import jax
import numpy as np

from train.loop import Trainer

spec = importlib.util.spec_from_file_location(
    "low_replay", pathlib.Path(__file__).with_name("2026-12-24-low-replay.py")
)
low_replay = importlib.util.module_from_spec(spec)
spec.loader.exec_module(low_replay)


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else "r32g16"
    config = low_replay.variant(name, 1)
    trainer = Trainer(config)
    ts = trainer.init()
    warmup = max(3, -(-config.learning_starts // config.steps_per_epoch) + 2)
    for _ in range(warmup):
        ts, log = trainer.epoch(ts)
    jax.block_until_ready((ts, log))
    assert bool(log.learning), "still before learning_starts"
    collect, learn = trainer._collect, trainer._learn_program(ts, True)
    plain = jax.jit(lambda ts: trainer.learn(ts.learner, ts.replay, ts.rng))
    jax.block_until_ready(plain(ts))
    times = {
        k: []
        for k in (
            "collect send",
            "collect device",
            "learn send, collect done",
            "learn send, collect running",
            "epoch device",
            "gradient steps send, collect running",
        )
    }
    for _ in range(10):
        tick = time.perf_counter()
        ts, rollout = collect(ts)
        times["collect send"].append(time.perf_counter() - tick)
        jax.block_until_ready((ts, rollout))
        times["collect device"].append(time.perf_counter() - tick)
        tick = time.perf_counter()
        ts, learned = learn(ts)
        times["learn send, collect done"].append(time.perf_counter() - tick)
        jax.block_until_ready((ts, learned))
        tick = time.perf_counter()
        ts, rollout = collect(ts)
        between = time.perf_counter()
        ts, learned = learn(ts)
        times["learn send, collect running"].append(time.perf_counter() - between)
        jax.block_until_ready((ts, learned))
        times["epoch device"].append(time.perf_counter() - tick)
        ts, rollout = collect(ts)
        between = time.perf_counter()
        out = plain(ts)
        times["gradient steps send, collect running"].append(time.perf_counter() - between)
        jax.block_until_ready((ts, out))
    print(
        json.dumps(
            {
                "variant": name,
                "device": jax.devices()[0].device_kind,
                "xla_flags": os.environ.get("XLA_FLAGS", ""),
                **{k: round(1e3 * float(np.median(v)), 2) for k, v in times.items()},
            }
        )
    )


if __name__ == "__main__":
    main()
