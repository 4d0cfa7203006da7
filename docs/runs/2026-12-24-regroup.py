"""The first convolution's input regrouping (`SpaceToDepthConv`) alone, in several forms: the
`gpu-sample-rich` preset's 2 x 1024 stacks of 64x64x4 uint8 frames to (15, 15, 64) bfloat16
blocks scaled by 1/255, each form jitted and timed alone (median of 20 calls after one), and
checked equal to the network's own regrouping up to the order of the 64 channels. One JSON
line per form.

    python3 docs/runs/2026-12-24-regroup.py [BATCH]

In learn's profile this regrouping, fused with the scaling, took 189 us a gradient step on an
H200 (a third of learn), though it moves 17 MB in and 30 MB out per 1024 stacks; storing its
inputs first (2026-12-24-input-pipeline.py) did not change it. The forms:

- `network`: as `SpaceToDepthConv` after `QNetwork`'s scaling: bfloat16, then the 6-D transpose;
- `uint8-first`: the same transpose on the uint8 frames, scaled after;
- `frame-major`: the 64 channels in (frame, row, column) order, not (row, column, frame), so
  the innermost 4 values of each output come from one input row (the kernel's rows would be
  reordered to match);
- `channels-first`: from stacks laid out (frame, height, width), as the replay stores them,
  with the frame-major channel order;
- `two-steps`: the rows regrouped first, then the columns, each its own transpose.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)

batch = int(sys.argv[1]) if len(sys.argv) > 1 else 2048
size, stack, block, out = 64, 4, 4, 15
used = block * out  # 60: the rows and columns an 8x8 kernel at stride 4 reads
scale = jnp.bfloat16


def network(frames):  # (B, 64, 64, 4) uint8 -> (B, 15, 15, 64) in (row, column, frame) order
    x = frames.astype(scale) / 255.0
    x = x[:, :used, :used].reshape(-1, out, block, out, block, stack).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, out, out, block * block * stack)


def uint8_first(frames):
    x = frames[:, :used, :used].reshape(-1, out, block, out, block, stack).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, out, out, block * block * stack).astype(scale) / 255.0


def frame_major(frames):  # channels in (frame, row, column) order
    x = frames[:, :used, :used].reshape(-1, out, block, out, block, stack).transpose(0, 1, 3, 5, 2, 4)
    return x.reshape(-1, out, out, block * block * stack).astype(scale) / 255.0


def channels_first(stacks):  # (B, 4, 64, 64) uint8, frame-major channels
    x = stacks[:, :, :used, :used].reshape(-1, stack, out, block, out, block).transpose(0, 2, 4, 1, 3, 5)
    return x.reshape(-1, out, out, block * block * stack).astype(scale) / 255.0


def two_steps(frames):
    x = frames[:, :used, :used].reshape(-1, out, block, used * stack)  # rows of blocks
    x = jnp.swapaxes(x, 2, 3).reshape(-1, out, out, block, stack, block)  # (B, i, j, c, f, r)
    x = x.transpose(0, 1, 2, 5, 3, 4)  # (B, i, j, r, c, f): the network's order
    return x.reshape(-1, out, out, block * block * stack).astype(scale) / 255.0


def to_network_order(y, order: str):
    """A frame-major result's channels in the network's (row, column, frame) order."""
    if order == "network":
        return y
    return y.reshape(*y.shape[:-1], stack, block, block).transpose(0, 1, 2, 4, 5, 3).reshape(y.shape)


frames = jax.random.randint(jax.random.PRNGKey(0), (batch, size, size, stack), 0, 256, jnp.int32).astype(jnp.uint8)
stacks = jnp.moveaxis(frames, -1, 1)
reference = np.asarray(jax.jit(network)(frames).astype(jnp.float32))
forms = {
    "network": (network, frames, "network"),
    "uint8-first": (uint8_first, frames, "network"),
    "frame-major": (frame_major, frames, "frame"),
    "channels-first": (channels_first, stacks, "frame"),
    "two-steps": (two_steps, frames, "network"),
}
for name, (fn, x, order) in forms.items():
    jitted = jax.jit(fn)
    y = jax.block_until_ready(jitted(x))
    times = []
    for _ in range(20):
        tick = time.perf_counter()
        jax.block_until_ready(jitted(x))
        times.append(time.perf_counter() - tick)
    same = np.array_equal(np.asarray(to_network_order(y, order).astype(jnp.float32)), reference)
    print(
        json.dumps(
            {
                "device": jax.devices()[0].device_kind,
                "form": name,
                "batch": batch,
                "median_us": 1e6 * float(np.median(times)),
                "fastest_us": 1e6 * float(np.min(times)),
                "equal_to_network": bool(same),
            }
        ),
        flush=True,
    )
