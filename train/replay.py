"""On-device replay of frames, with frame stacks rebuilt when sampled.

Why not flashbax: its buffers store each observation as given, so a 4-frame stack would be
stored four times over (16 KiB per 64x64 transition). Here each env step stores its newest
frame once (4 KiB) with its episode step count; a sample gathers a window of
`frame_stack + n_step` consecutive steps of one env and rebuilds both stacks, s and s', repeating
the first frame of an episode the way the environment does at a reset. Next observations are
never stored separately.

With `n_step` > 1 a sample's reward is the discounted sum of up to `n_step` rewards and s' the
state that many steps later, both cut where the episode ends: at a termination (no bootstrap)
or a truncation (the bootstrap from the episode's true last state, which the next step stored
as its reset item).

Layout: time-major rings `(steps_per_env, num_envs, ...)` with one write index, since all envs
step in lockstep. Pure functions of a `ReplayState` pytree; everything stays uint8 on device.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Item:
    """What one env step stores (each field has leading axes (num_envs,) when added)."""

    frame: jax.Array  # (H, W) uint8, the newest frame of the observation s
    step_count: jax.Array  # int32, steps of the episode before s
    action: jax.Array  # int32
    reward: jax.Array  # float32, the learner's reward of the step from s (train.losses.learning_rewards)
    terminated: jax.Array  # bool, the step from s ended the episode at the goal
    is_reset: jax.Array  # bool, s was a finished episode's state: the action only reset it
    aux: jax.Array  # (aux_size,) float32, auxiliary targets of s (`train.auxiliary`; empty when off)


@struct.dataclass
class ReplayState:
    items: Item  # fields with leading (steps_per_env, num_envs)
    write_index: jax.Array  # int32, next time slot to write
    count: jax.Array  # int32, time slots filled (<= steps_per_env)


@struct.dataclass
class Batch:
    """Transitions sampled for a gradient step."""

    obs: jax.Array  # (B, H, W, stack) uint8
    action: jax.Array  # (B,)
    reward: jax.Array  # (B,) the discounted sum of the (up to n_step) rewards to next_obs
    terminated: jax.Array  # (B,) the episode reached the goal before next_obs: no bootstrap
    next_obs: jax.Array  # (B, H, W, stack) uint8
    valid: jax.Array  # (B,) bool: a real transition (not a reset step)
    discount: jax.Array  # (B,) gamma ** steps * (1 - terminated): the bootstrap's weight
    aux: jax.Array  # (B, aux_size) auxiliary targets of obs


@dataclasses.dataclass(frozen=True)
class FrameReplay:
    """A replay buffer of `capacity` transitions over `num_envs` envs."""

    capacity: int
    num_envs: int
    frame_shape: tuple[int, int]
    frame_stack: int
    n_step: int = 1
    """Steps summed into a sample's reward before it bootstraps."""
    gamma: float = 0.95
    """Discount of the n-step sums and of the bootstrap."""
    aux_size: int = 0
    """Auxiliary targets stored per step (`train.auxiliary`; 0: none)."""

    @property
    def steps_per_env(self) -> int:
        return self.capacity // self.num_envs

    @property
    def window(self) -> int:
        return self.frame_stack + self.n_step

    def bytes_per_transition(self) -> int:
        """Device bytes stored per transition."""
        h, w = self.frame_shape
        return h * w + 4 + 4 + 4 + 1 + 1 + 4 * self.aux_size

    def init(self) -> ReplayState:
        shape = (self.steps_per_env, self.num_envs)
        items = Item(
            frame=jnp.zeros((*shape, *self.frame_shape), jnp.uint8),
            step_count=jnp.zeros(shape, jnp.int32),
            action=jnp.zeros(shape, jnp.int32),
            reward=jnp.zeros(shape, jnp.float32),
            terminated=jnp.zeros(shape, bool),
            is_reset=jnp.ones(shape, bool),
            aux=jnp.zeros((*shape, self.aux_size), jnp.float32),
        )
        return ReplayState(items=items, write_index=jnp.zeros((), jnp.int32), count=jnp.zeros((), jnp.int32))

    def add(self, state: ReplayState, item: Item) -> ReplayState:
        """Appends one step of every env (fields with leading axis num_envs)."""
        items = jax.tree.map(lambda store, new: store.at[state.write_index].set(new), state.items, item)
        return ReplayState(
            items=items,
            write_index=(state.write_index + 1) % self.steps_per_env,
            count=jnp.minimum(state.count + 1, self.steps_per_env),
        )

    def num_transitions(self, state: ReplayState) -> jax.Array:
        """Transitions that can be sampled now."""
        return jnp.maximum(state.count - self.window + 1, 0) * self.num_envs

    def sample(self, state: ReplayState, rng: jax.Array, batch_size: int) -> Batch:
        """Uniform transitions among those whose whole window is stored."""
        k_env, k_time = jax.random.split(rng)
        env = jax.random.randint(k_env, (batch_size,), 0, self.num_envs)
        windows = jnp.maximum(state.count - self.window + 1, 1)
        offset = jax.random.randint(k_time, (batch_size,), 0, windows)
        oldest = (state.write_index - state.count) % self.steps_per_env
        times = (oldest + offset[:, None] + jnp.arange(self.window)) % self.steps_per_env  # (B, window)
        window = jax.tree.map(lambda x: x[times, env[:, None]], state.items)  # (B, window, ...)
        k = self.frame_stack

        def stack_at(position):
            # Slot j (oldest first) of the stack at window position p is frame p - min(k-1-j, c).
            # `position` is (B,): one window position per sample.
            count = jnp.take_along_axis(window.step_count, position[:, None], axis=1)
            back = jnp.minimum(jnp.arange(k - 1, -1, -1)[None, :], count)
            frames = jnp.take_along_axis(window.frame, (position[:, None] - back)[:, :, None, None], axis=1)
            return jnp.moveaxis(frames, 1, -1)  # (B, H, W, k)

        n, last = self.n_step, k - 1  # the transition's s sits at window position k - 1
        terminated = window.terminated[:, last : last + n]  # (B, n): step i from s reached the goal
        # Step i ended the episode if it reached the goal or the next item is a finished state.
        ended = terminated | window.is_reset[:, last + 1 : last + n + 1]
        steps = jnp.where(ended.any(axis=1), jnp.argmax(ended, axis=1) + 1, n)  # (B,) in 1..n
        powers = self.gamma ** jnp.arange(n, dtype=jnp.float32)
        summed = jnp.arange(n)[None, :] < steps[:, None]
        reward = jnp.sum(jnp.where(summed, powers * window.reward[:, last : last + n], 0.0), axis=1)
        cut = jnp.take_along_axis(terminated, (steps - 1)[:, None], axis=1)[:, 0]
        full = jnp.full((batch_size,), last)
        return Batch(
            obs=stack_at(full),
            action=window.action[:, last],
            reward=reward,
            terminated=cut,
            next_obs=stack_at(full + steps),
            valid=~window.is_reset[:, last] & (state.count >= self.window),
            discount=self.gamma ** steps.astype(jnp.float32) * (1.0 - cut.astype(jnp.float32)),
            aux=window.aux[:, last],
        )
