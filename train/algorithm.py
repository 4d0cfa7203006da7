"""What a learning algorithm gives the training machinery (`train.loop.Trainer`).

The machinery steps the envs, stores their transitions in the replay, samples batches,
shards, compiles, loops over epochs, evaluates, logs and checkpoints; an algorithm says how
to act and how to learn from a batch, with pure, jittable functions of its own state (a
pytree, replicated over the devices). Double DQN (`train.ddqn.DDQN`) is one.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from train.replay import Batch


class LearnerState(Protocol):
    """An algorithm's state: networks, optimizer state, counters."""

    params: Any
    """The online parameters: what the rollout's `act` takes."""
    policy_params: Any
    """The policy's parameters (the same structure): what `action_values` takes, what
    evaluations grade and what a run exports; `params` itself or an average of it."""
    grad_steps: jax.Array
    """int32, gradient steps so far."""


class Algorithm(Protocol):
    """A learner of a discrete-action policy from replayed transitions."""

    aux_size: int
    """Auxiliary targets (`train.auxiliary`) the replay stores per transition for it (0: none)."""

    def init(self, key: jax.Array) -> LearnerState:
        """The initial state."""

    def epsilon(self, env_steps: jax.Array) -> jax.Array:
        """The rollout's exploration rate after `env_steps` env steps (all envs together)."""

    def act(self, params, obs: jax.Array, keys: jax.Array, epsilon: jax.Array) -> jax.Array:
        """(batch,) int32 actions for observations (batch, H, W, stack) uint8; `keys` are two
        PRNG keys (`jax.random.split(key)`)."""

    def action_values(self, params, obs: jax.Array) -> jax.Array:
        """(batch, num_actions) values whose argmax is the greedy action (what evaluations run)."""

    def update(self, state: LearnerState, batch: Batch, key: jax.Array) -> tuple[LearnerState, NamedTuple]:
        """One gradient step on a batch: the new state and the step's metrics, float32 scalars
        with at least `loss` (a run stops where it is not finite)."""


def epsilon_greedy(values: jax.Array, keys: jax.Array, epsilon: jax.Array) -> jax.Array:
    """(batch,) int32: the argmax of `values` (batch, num_actions), or with probability
    `epsilon` a uniformly random action; `keys`: one key for the random actions, one for the draws."""
    k_random, k_explore = keys
    batch, num_actions = values.shape
    random_actions = jax.random.randint(k_random, (batch,), 0, num_actions)
    explore = jax.random.uniform(k_explore, (batch,)) < epsilon
    return jnp.where(explore, random_actions, jnp.argmax(values, axis=-1)).astype(jnp.int32)
