"""Where the learner's input pipeline loses its time: the `gpu-sample-rich` preset's learn
program with the replay's sampled frames, its stacks and the shifted stacks each materialized
(`jax.lax.optimization_barrier`) or fused as XLA likes, timed on the same replay. One JSON line
per variant.

    python3 docs/runs/2026-12-24-input-pipeline.py pallas base stacks shifted window all

(`PRESET=tiny` for another preset.) On a GPU, compilations differ in more than the barriers
(autotuning picks), so equal sums are expected on a CPU only.
The profile (2026-12-24-epoch-profile.py, command buffers off) put a third of learn's GPU time
in one loop fusion ending in the first convolution's space-to-depth transpose (`.../div`):
189 us a gradient step for 2 x 1024 stacks of 4 frames, 64x64 uint8 (34 MB of bfloat16 out).
The variants tell whether that fusion is slow because of what XLA fused into it (the replay's
gathers, the stacking, the DrQ shift) or because of the transpose itself. Each barrier changes
where values are stored, never what they are: every variant's loss and parameters after the
timed steps are compared with the base variant's.
"""

import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
import train.ddqn
import train.replay
from train.augment import random_shift
from train.config import PRESETS
from train.loop import Trainer

barrier = jax.lax.optimization_barrier
kernel, variants = sys.argv[1], sys.argv[2:]
config = PRESETS[os.environ.get("PRESET", "gpu-sample-rich")]
render = dataclasses.replace(config.env.render, kernel=kernel)
config = dataclasses.replace(config, env=dataclasses.replace(config.env, render=render))
original_sample = train.replay.FrameReplay.sample
original_take = jnp.take_along_axis


def patch(variant: str) -> None:
    """Puts the variant's barriers in place (the base variant: none)."""
    stacks = variant in ("stacks", "all")
    shifted = variant in ("shifted", "all")
    window = variant in ("window", "all")

    def shift(rng, frames, pad):
        frames = barrier(frames) if stacks else frames
        out = random_shift(rng, frames, pad)
        return barrier(out) if shifted else out

    def take(array, indices, axis=None, **kwargs):  # the stack's frames, read from the window
        if window and array.ndim == 4 and array.dtype == jnp.uint8:
            array = barrier(array)
        return original_take(array, indices, axis=axis, **kwargs)

    train.ddqn.random_shift = shift
    train.replay.jnp = type("jnp_with_barrier", (), {"__getattr__": lambda self, name: getattr(jnp, name)})()
    train.replay.jnp.take_along_axis = take


def timed(fn, ts, calls: int):
    ts, log = fn(ts)
    jax.block_until_ready(ts)
    tick = time.perf_counter()
    for _ in range(calls):
        ts, log = fn(ts)
    jax.block_until_ready(ts)
    return ts, log, 1e3 * (time.perf_counter() - tick) / calls


reference = None
for variant in variants:
    patch(variant)
    trainer = Trainer(config)
    ts = trainer.init()
    for _ in range(3):  # past learning_starts
        ts, log = trainer.epoch(ts)
    assert bool(log.learning)
    learn = trainer._learn_program(ts)
    ts, _, collect_ms = timed(trainer._collect, ts, 10)
    ts, log, learn_ms = timed(learn, ts, 10)
    loss = float(log.metrics.loss)
    checksum = float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(ts.learner.params)))
    if reference is None:
        reference = (loss, checksum)
    print(
        json.dumps(
            {
                "device": jax.devices()[0].device_kind,
                "variant": variant,
                "collect_ms": collect_ms,
                "learn_ms": learn_ms,
                "gradient_step_ms": learn_ms / config.updates_per_epoch,
                "loss": loss,
                "params_abs_sum": checksum,
                "same_as_first": (loss, checksum) == reference,
            }
        ),
        flush=True,
    )
