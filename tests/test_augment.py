"""DrQ's random shift: uint8 and shapes kept, every frame of a stack moved alike, edges repeated."""

import jax
import jax.numpy as jnp
import numpy as np

from train.augment import random_shift


def test_random_shift_keeps_dtype_and_shape_and_moves_a_stack_as_one():
    rng = np.random.default_rng(0)
    frames = jnp.asarray(rng.integers(0, 256, (64, 16, 16, 4)), jnp.uint8)
    shifted = jax.jit(random_shift, static_argnums=2)(jax.random.PRNGKey(1), frames, 2)
    assert shifted.dtype == jnp.uint8 and shifted.shape == frames.shape
    padded = np.pad(np.asarray(frames), ((0, 0), (2, 2), (2, 2), (0, 0)), mode="edge")
    offsets = set()
    for i in range(frames.shape[0]):
        # The crop of the edge-padded image at one offset, for all four frames together.
        matches = [
            (dy, dx)
            for dy in range(5)
            for dx in range(5)
            if np.array_equal(np.asarray(shifted[i]), padded[i, dy : dy + 16, dx : dx + 16])
        ]
        assert matches, f"observation {i} is no shifted crop of its padded self"
        offsets.add(matches[0])
    assert len(offsets) > 12  # 25 possible offsets, drawn independently per observation


def test_no_pad_is_the_identity():
    frames = jnp.arange(2 * 4 * 4 * 2, dtype=jnp.uint8).reshape(2, 4, 4, 2)
    assert random_shift(jax.random.PRNGKey(0), frames, 0) is frames
