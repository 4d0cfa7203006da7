"""A/B of the `cpu` preset's learner per epoch: 64 gradient steps of 64 (the preset) against 32
of 128 (the same transitions sampled per env step).

Both epochs' gradient steps are compiled in one process and timed in turns on a full replay of
random frames, so a host whose speed drifts slows both alike.
Usage: python3 docs/runs/2026-12-22-batch-ab.py [ROUNDS] (run from the repository root).
"""

import dataclasses
import statistics
import sys
import time

import jax

import mjx_peg  # noqa: F401  (XLA flags before JAX starts)
from benchmarks.learner import filled_replay
from train.config import PRESETS
from train.loop import Trainer


def main(rounds: int) -> None:
    preset = PRESETS["cpu"]
    configs = {"64 x 64": preset, "32 x 128": dataclasses.replace(preset, batch_size=128, replay_ratio=0.125)}
    learn = {}
    for name, config in configs.items():
        trainer = Trainer(config, devices=jax.devices()[:1])
        learner = trainer.algorithm.init(jax.random.PRNGKey(0))  # fresh params, the target a copy
        replay = filled_replay(trainer, jax.random.PRNGKey(1))
        learn[name] = (jax.jit(trainer.learn).lower(learner, replay, jax.random.PRNGKey(2)).compile(), learner, replay)
    seconds = {name: [] for name in learn}
    for k in range(rounds):
        for name, (f, learner, replay) in learn.items():
            tick = time.perf_counter()
            jax.block_until_ready(f(learner, replay, jax.random.PRNGKey(4 + k)))
            seconds[name].append(time.perf_counter() - tick)
    print(f"device: {jax.devices()[0].device_kind}; {rounds} rounds of one epoch's gradient steps each")
    for name, times in seconds.items():
        median, fastest = 1e3 * statistics.median(times), 1e3 * min(times)
        print(f"{name:>9}: {median:.0f} ms per epoch (median), {fastest:.0f} (fastest)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
