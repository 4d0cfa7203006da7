"""The first convolution's input regrouping (`SpaceToDepthConv`) alone, in several forms: the
`gpu-sample-rich` preset's 2 x 1024 stacks of 64x64x4 uint8 frames to (16, 16, 64) bfloat16
blocks scaled by 1/255, each form jitted and timed alone (median of 20 calls after one), and
checked equal to the network's own regrouping up to the order of the 64 channels. One JSON
line per form.

    python3 docs/runs/2026-12-24-regroup.py [BATCH]

In learn's profile this regrouping, fused with the scaling, took 189 us a gradient step on an
H200 (a third of learn), though it moves 17 MB in and 34 MB out per 1024 stacks; storing its
inputs first (2026-12-24-input-pipeline.py) did not change it. The forms:

- `network`: as `SpaceToDepthConv` after `QNetwork`'s scaling: bfloat16, then the 6-D transpose;
- `uint8-first`: the same transpose on the uint8 frames, scaled after;
- `frame-major`: the 64 channels in (frame, row, column) order, not (row, column, frame), so
  the innermost 4 values of each output come from one input row (the kernel's rows would be
  reordered to match);
- `channels-first`: from stacks laid out (frame, height, width), as the replay stores them,
  with the frame-major channel order;
- `two-steps`: the rows regrouped first, then the columns, each its own transpose;
- `blocked-store`: from frames stored already regrouped, (4, 16, 16, 16) per stack (the replay
  would store each frame's 4x4 blocks as its 16 channels), so only the frame axis moves.

Then the first layer itself (16 features, 8x8 at stride 4, bfloat16), its forward pass and its
filter gradient as learn needs them (`jax.value_and_grad` of the sum of squares over the
kernel), from each input layout: `network` (the regrouping above, then a 2x2 convolution at
stride 1), `nchw-strided` (the stacks as the replay gathers them, (4, 64, 64), in a plain
8x8 stride-4 convolution), `nhwc-strided` (as `nn.Conv`) and `blocked-store`. `network` is
checked equal to `SpaceToDepthConv` itself, and each other layout against it to bfloat16's
rounding.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
from train.networks import SpaceToDepthConv

batch = int(sys.argv[1]) if len(sys.argv) > 1 else 2048
size, stack, block, out = 64, 4, 4, 16  # out: blocks a side, for a 15x15 output of the 8x8 kernel
used = block * out  # 64: the rows and columns an 8x8 kernel at stride 4 reads
scale = jnp.bfloat16


def network(frames):  # (B, 64, 64, 4) uint8 -> (B, 16, 16, 64) in (row, column, frame) order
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


def blocked_store(blocked):  # (B, 4, 16, 16, 16) uint8, frame-major channels
    x = jnp.moveaxis(blocked, 1, 3)  # (B, 16, 16, 4, 16)
    return x.reshape(-1, out, out, block * block * stack).astype(scale) / 255.0


def to_network_order(y, order: str):
    """A frame-major result's channels in the network's (row, column, frame) order."""
    if order == "network":
        return y
    return y.reshape(*y.shape[:-1], stack, block, block).transpose(0, 1, 2, 4, 5, 3).reshape(y.shape)


frames = jax.random.randint(jax.random.PRNGKey(0), (batch, size, size, stack), 0, 256, jnp.int32).astype(jnp.uint8)
stacks = jnp.moveaxis(frames, -1, 1)
blocked = stacks.reshape(batch, stack, size // block, block, size // block, block).transpose(0, 1, 2, 4, 3, 5)
blocked = blocked.reshape(batch, stack, size // block, size // block, block * block)
reference = np.asarray(jax.jit(network)(frames).astype(jnp.float32))
forms = {
    "network": (network, frames, "network"),
    "uint8-first": (uint8_first, frames, "network"),
    "frame-major": (frame_major, frames, "frame"),
    "channels-first": (channels_first, stacks, "frame"),
    "two-steps": (two_steps, frames, "network"),
    "blocked-store": (blocked_store, blocked, "frame"),
}


def timed(jitted, *args):
    """The result of one call, and the median and fastest of 20 calls after it, in microseconds."""
    y = jax.block_until_ready(jitted(*args))
    times = []
    for _ in range(20):
        tick = time.perf_counter()
        jax.block_until_ready(jitted(*args))
        times.append(time.perf_counter() - tick)
    return y, 1e6 * float(np.median(times)), 1e6 * float(np.min(times))


for name, (fn, x, order) in forms.items():
    y, median, fastest = timed(jax.jit(fn), x)
    same = np.array_equal(np.asarray(to_network_order(y, order).astype(jnp.float32)), reference)
    print(
        json.dumps(
            {
                "device": jax.devices()[0].device_kind,
                "form": name,
                "batch": batch,
                "median_us": median,
                "fastest_us": fastest,
                "equal_to_network": bool(same),
            }
        ),
        flush=True,
    )

features, kernel_size = 16, 8
kernel = jax.random.normal(jax.random.PRNGKey(1), (kernel_size, kernel_size, stack, features)) * 0.05
to_blocks = (kernel_size // block, block, kernel_size // block, block, stack, features)


def network_kernel_of(w):
    return w.reshape(to_blocks).transpose(0, 2, 1, 3, 4, 5).reshape(2, 2, -1, features)


def frame_major_kernel_of(w):
    return w.reshape(to_blocks).transpose(0, 2, 4, 1, 3, 5).reshape(2, 2, -1, features)


def conv(x, w, stride, layout):
    y = jax.lax.conv_general_dilated(
        x, w.astype(scale), (stride, stride), "VALID", dimension_numbers=(layout, "HWIO", "NHWC")
    )
    return jnp.sum(jnp.square(y.astype(jnp.float32))), y


layers = {
    "network": (lambda w, x: conv(network(x), network_kernel_of(w), 1, "NHWC"), frames),
    "nchw-strided": (lambda w, x: conv(x.astype(scale) / 255.0, w, 4, "NCHW"), stacks),
    "nhwc-strided": (lambda w, x: conv(x.astype(scale) / 255.0, w, 4, "NHWC"), frames),
    "blocked-store": (lambda w, x: conv(blocked_store(x), frame_major_kernel_of(w), 1, "NHWC"), blocked),
}


# The `network` layer is `train.networks.SpaceToDepthConv` itself (after `QNetwork`'s scaling).
s2d = SpaceToDepthConv(features, kernel_size, block, dtype=scale)
params = {"params": {"kernel": kernel, "bias": jnp.zeros(features)}}
own = jax.jit(s2d.apply)(params, frames.astype(scale) / 255.0)
assert np.array_equal(np.asarray(own), np.asarray(jax.jit(layers["network"][0])(kernel, frames)[1])), "network"

outputs = {}
for name, (loss, x) in layers.items():
    step = jax.jit(jax.value_and_grad(loss, has_aux=True))
    ((_, y), grad), median, fastest = timed(step, kernel, x)
    outputs[name] = (np.asarray(y.astype(jnp.float32)), np.asarray(grad))
    y0, g0 = outputs["network"]
    print(
        json.dumps(
            {
                "device": jax.devices()[0].device_kind,
                "layer": name,
                "batch": batch,
                "median_us": median,
                "fastest_us": fastest,
                "output_max_error": float(np.max(np.abs(outputs[name][0] - y0))),
                "output_max": float(np.max(np.abs(y0))),
                "grad_relative_error": float(np.max(np.abs(outputs[name][1] - g0)) / np.max(np.abs(g0))),
            }
        ),
        flush=True,
    )
