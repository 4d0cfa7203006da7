"""The Double DQN target and loss, written for one transition and vmapped."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import optax


def double_q_target(reward, discount, q_next_online, q_next_target):
    """y = r + discount * Q_target(s', argmax_a Q_online(s', a)) for one transition.

    `discount` is gamma * (1 - terminated): zero after a termination, gamma after a
    truncation or a plain step, so the learner bootstraps through truncations.
    """
    chex.assert_rank([reward, discount, q_next_online, q_next_target], [0, 0, 1, 1])
    best_action = jnp.argmax(q_next_online)
    return reward + discount * q_next_target[best_action]


def double_q_td_error(q, action, reward, discount, q_next_online, q_next_target):
    """TD error of one transition: stop_gradient(y) - Q(s, a)."""
    chex.assert_rank([q, action], [1, 0])
    target = double_q_target(reward, discount, q_next_online, q_next_target)
    return jax.lax.stop_gradient(target) - q[action]


batched_td_error = jax.vmap(double_q_td_error)


def ddqn_loss(q, actions, rewards, discounts, q_next_online, q_next_target, weights, huber_delta: float):
    """Mean Huber loss of the batch's TD errors, over transitions with weight 1.

    Args:
        q: (batch, num_actions) online values at s.
        actions: (batch,) int actions taken.
        rewards, discounts: (batch,).
        q_next_online, q_next_target: (batch, num_actions) values at s'.
        weights: (batch,) 1 for a real transition, 0 for a masked one.

    Returns:
        (loss, td_errors)
    """
    td = batched_td_error(q, actions, rewards, discounts, q_next_online, q_next_target)
    losses = optax.huber_loss(td, delta=huber_delta)
    loss = jnp.sum(losses * weights) / jnp.maximum(jnp.sum(weights), 1.0)
    return loss, td
