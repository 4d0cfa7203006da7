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


def learning_rewards(reward, wall_switch, *, mask_wall_switches: bool, clip, transform: str, scale: float):
    """The reward the learner sees: Eq. 1's reward after the trainer's processing.

    In order: rewards across a change of grasp wall are zeroed (if `mask_wall_switches`),
    clipped to [-clip, clip] in Eq. 1's units (if `clip`), transformed, and scaled.
    `transform="signed_sqrt"` inverts Eq. 1's signed square, sign(r) sqrt(|r|), which gives back
    the progress d_t - d_t+1 (or the angle's): a difference of potentials, so no closed loop of
    moves earns a positive undiscounted return, while Eq. 1 itself pays for some (three 6 mm
    steps away and two 9 mm steps back earn -108 + 162).
    """
    if mask_wall_switches:
        reward = jnp.where(wall_switch, 0.0, reward)
    if clip is not None:
        reward = jnp.clip(reward, -clip, clip)
    if transform == "signed_sqrt":
        reward = jnp.sign(reward) * jnp.sqrt(jnp.abs(reward))
    elif transform != "paper":
        raise ValueError(f"reward_transform: unknown transform {transform!r}")
    return reward * scale
