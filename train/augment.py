"""Image augmentation for the learner: DrQ's random shift (Kostrikov, Yarats and Fergus, 2020).

Each sampled observation is padded by `pad` pixels (repeating its border) and cropped back to
its size at a random offset, one offset per observation for all its stacked frames. uint8 in,
uint8 out; the environment and the replay never see it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def random_shift(rng: jax.Array, frames: jax.Array, pad: int) -> jax.Array:
    """`frames` (batch, H, W, stack), each shifted by up to `pad` pixels in x and y (edges repeated)."""
    if pad == 0:
        return frames
    batch, height, width, _ = frames.shape
    padded = jnp.pad(frames, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(rng, (batch, 2), 0, 2 * pad + 1)

    def crop(image, offset):
        return jax.lax.dynamic_slice(image, (offset[0], offset[1], 0), (height, width, image.shape[-1]))

    return jax.vmap(crop)(padded, offsets)
