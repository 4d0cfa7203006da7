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


def learning_rewards(config, eq1_reward, wall_switch, distance_gain_mm, angle_gain_deg, terminated):
    """The reward the learner sees for a step, from what the environment reports.

    `config` is the TrainConfig (its `reward_*` fields, `mask_wall_switches`, `angle_weight`
    and `success_bonus`); the other arguments are per-step arrays: Eq. 1's reward, whether the
    grasp wall changed within d_threshold, d_t - d_t+1 (mm), dtheta_t - dtheta_t+1 (degrees),
    and whether the step reached the goal.

    - "paper": Eq. 1, with rewards across a change of grasp wall zeroed (if
      `mask_wall_switches`) and clipped to [-reward_clip, reward_clip] (if set).
    - "signed_sqrt": the same, then sign(r) sqrt(|r|), which gives back the progress in mm or
      degrees (three 6 mm steps away and two 9 mm steps back earn -108 + 162 under Eq. 1,
      0 here). Its regime still depends on d_t+1, so a loop still pays: out of d_threshold
      (8 to 12 mm) while turning away from the wall (30 to 40 degrees), then back, earns -4 + 10.
    - "progress": a difference of one potential, Phi(s) = -(d + angle_weight * dtheta), plus
      `success_bonus` on the step that reaches the goal. No closed loop of moves earns an
      undiscounted return, wall changes included (Phi jumps there, and jumps back), and the goal
      is worth more than any hovering near it. Neither masked nor clipped.

    The result is multiplied by `reward_scale`.
    """
    transform = config.reward_transform
    if transform == "progress":
        reward = distance_gain_mm + config.angle_weight * angle_gain_deg
        reward = reward + config.success_bonus * terminated.astype(reward.dtype)
    elif transform in ("paper", "signed_sqrt"):
        reward = eq1_reward
        if config.mask_wall_switches:
            reward = jnp.where(wall_switch, 0.0, reward)
        if config.reward_clip is not None:
            reward = jnp.clip(reward, -config.reward_clip, config.reward_clip)
        if transform == "signed_sqrt":
            reward = jnp.sign(reward) * jnp.sqrt(jnp.abs(reward))
    else:
        raise ValueError(f"reward_transform: unknown transform {transform!r}")
    return reward * config.reward_scale
