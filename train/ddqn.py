"""Double DQN as an algorithm of the training machinery (`train.algorithm`).

An online Q-network acts epsilon-greedily and learns from replayed (n-step) transitions
towards Double Q targets of a target network (`train.losses`), copied from it every
`target_period` gradient steps or Polyak-averaged; optionally with DrQ's random shift of the
observations (`train.augment`), an auxiliary regression head (`train.auxiliary`) and a moving
average of the online weights as the policy that evaluations grade and runs export.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from train.algorithm import epsilon_greedy
from train.augment import random_shift
from train.auxiliary import AUX_SIZE
from train.config import TrainConfig
from train.losses import ddqn_loss
from train.networks import QNetwork
from train.replay import Batch


@struct.dataclass
class DDQNState:
    params: dict
    target_params: dict
    opt_state: optax.OptState
    grad_steps: jax.Array  # int32
    average_params: dict | None = None
    """The moving average of `params` (`TrainConfig.policy_average_tau`); None without one."""

    @property
    def policy_params(self) -> dict:
        """What evaluations grade and a run exports: `average_params` if kept, else `params`."""
        return self.params if self.average_params is None else self.average_params


class DDQNMetrics(NamedTuple):
    """What a gradient step reports."""

    loss: jax.Array
    q_mean: jax.Array  # mean online value of the batch's observations, all actions


def learning_rate(config: TrainConfig) -> float | optax.Schedule:
    """Adam's step size: `learning_rate`, or linear from it to `learning_rate_end` over the
    run's gradient steps (Adam's own count, so a resumed run goes on where it was)."""
    if config.learning_rate_end is None:
        return config.learning_rate
    return optax.linear_schedule(config.learning_rate, config.learning_rate_end, config.total_gradient_steps)


@dataclasses.dataclass(frozen=True, eq=False)
class DDQN:
    """Double DQN with the hyperparameters of a `TrainConfig` (see the module docstring)."""

    config: TrainConfig
    network: QNetwork
    optimizer: optax.GradientTransformation
    epsilon: optax.Schedule
    """The rollout's exploration rate after so many env steps: linear from `epsilon_start` to `epsilon_end`."""
    observation_shape: tuple[int, ...]
    """(H, W, frame_stack) of the uint8 observations."""
    aux_size: int = 0

    @classmethod
    def from_config(cls, config: TrainConfig, num_actions: int, observation_shape: tuple[int, ...]) -> DDQN:
        aux_size = AUX_SIZE if config.aux_weight > 0 else 0
        return cls(
            config=config,
            network=QNetwork(config.network, num_actions, aux_outputs=aux_size),
            optimizer=optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(learning_rate(config))),
            epsilon=optax.linear_schedule(config.epsilon_start, config.epsilon_end, config.epsilon_decay_steps),
            observation_shape=tuple(observation_shape),
            aux_size=aux_size,
        )

    def init(self, key: jax.Array) -> DDQNState:
        """Fresh online parameters; the target (and the moving average, if kept) a copy of them."""
        obs = jnp.zeros((1, *self.observation_shape), jnp.uint8)
        params = self.network.init(key, obs, with_aux=self.aux_size > 0)
        return DDQNState(
            params=params,
            target_params=params,
            opt_state=self.optimizer.init(params),
            grad_steps=jnp.zeros((), jnp.int32),
            average_params=None if self.config.policy_average_tau is None else params,
        )

    def action_values(self, params, obs: jax.Array) -> jax.Array:
        return self.network.apply(params, obs)

    def act(self, params, obs: jax.Array, keys: jax.Array, epsilon: jax.Array) -> jax.Array:
        """Epsilon-greedy actions of the online network."""
        return epsilon_greedy(self.network.apply(params, obs), keys, epsilon)

    def loss(self, params, target_params, batch: Batch, key: jax.Array):
        """`(loss, mean Q)` of a batch: the Huber loss of its Double Q TD errors over valid
        transitions, plus `aux_weight` times the auxiliary regression's."""
        cfg = self.config
        k_obs, k_next = jax.random.split(key)
        obs = random_shift(k_obs, batch.obs, cfg.augment_pad)
        next_obs = random_shift(k_next, batch.next_obs, cfg.augment_pad)
        if self.aux_size:
            q, aux = self.network.apply(params, obs, with_aux=True)
        else:
            q, aux = self.network.apply(params, obs), None
        q_next_online = jax.lax.stop_gradient(self.network.apply(params, next_obs))
        q_next_target = self.network.apply(target_params, next_obs)
        loss, _ = ddqn_loss(
            q,
            batch.action,
            batch.reward,
            batch.discount,  # gamma ** steps (1 - terminated): the n-step bootstrap's weight
            q_next_online,
            q_next_target,
            batch.valid.astype(jnp.float32),
            cfg.huber_delta,
        )
        if aux is not None:  # the auxiliary regression, over the same (valid) transitions
            weights = batch.valid.astype(jnp.float32)
            squared = jnp.mean(jnp.square(aux - batch.aux), axis=-1)
            loss = loss + cfg.aux_weight * jnp.sum(squared * weights) / jnp.maximum(jnp.sum(weights), 1.0)
        return loss, jnp.mean(q)

    def update(self, state: DDQNState, batch: Batch, key: jax.Array) -> tuple[DDQNState, DDQNMetrics]:
        """One Adam step on `loss`, then the target update of the new gradient step count and
        the moving average's step."""
        cfg = self.config
        (loss, q_mean), grads = jax.value_and_grad(self.loss, has_aux=True)(
            state.params, state.target_params, batch, key
        )
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        grad_steps = state.grad_steps + 1
        if cfg.target_update == "hard":
            target_params = optax.periodic_update(params, state.target_params, grad_steps, cfg.target_period)
        else:
            target_params = optax.incremental_update(params, state.target_params, cfg.polyak_tau)
        average_params = state.average_params
        if average_params is not None:
            average_params = optax.incremental_update(params, average_params, cfg.policy_average_tau)
        new_state = DDQNState(
            params=params,
            target_params=target_params,
            opt_state=opt_state,
            grad_steps=grad_steps,
            average_params=average_params,
        )
        return new_state, DDQNMetrics(loss=loss, q_mean=q_mean)
