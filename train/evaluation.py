"""Greedy evaluation of a policy on fresh episodes: a function of an env and the policy's network.

`run_episodes(env, values, params, ...)` is the pure function: `values(params, obs)` gives
the action values the policy is greedy in (a Q-network's `apply`; a `Trainer`'s algorithm's
`action_values`). `Evaluator` compiles it once per number of episodes; a training run's
evaluations and `mjx-peg eval` both run it.
"""

from __future__ import annotations

import concurrent.futures
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh

from train.algorithm import epsilon_greedy
from train.sharding import barrier, ready_everywhere, split_along, to_host

LOOP_WINDOW = 8
"""Setpoints an evaluation remembers per episode to tell a failure that loops (`EvalResult.looped`)."""


@struct.dataclass
class EvalResult:
    """Per-episode results of a greedy evaluation, each (num_episodes,)."""

    success: jax.Array
    length: jax.Array
    episode_return: jax.Array
    final_distance_mm: jax.Array
    final_angle_deg: jax.Array
    position: jax.Array
    looped: jax.Array  # the episode's last setpoint repeats one of the LOOP_WINDOW before it


class _Outcome(NamedTuple):
    """How each episode ended, written at its last step."""

    success: jax.Array
    length: jax.Array
    episode_return: jax.Array
    final_distance_mm: jax.Array
    final_angle_deg: jax.Array
    looped: jax.Array


def run_episodes(
    env,
    values: Callable | None,
    params,
    rng: jax.Array,
    epsilon: jax.Array,
    num_episodes: int,
    mesh: Mesh | None = None,
) -> EvalResult:
    """The policy on `num_episodes` fresh episodes of `env` (each runs to its end): greedy in
    `values(params, obs)`, or with probability `epsilon` a uniformly random action instead.

    The start states depend on `rng` alone. `values` None: the uniformly random policy (no
    network; `params` and `epsilon` unused). With a `mesh` whose size divides `num_episodes`,
    the episodes are split over its devices.
    """
    # The episodes start as finished ones whose first step resets them to `batch_reset(rng,
    # num_episodes)`'s states: the program steps the env and never resets it on its own.
    states = env.batch_finished(rng, num_episodes)
    if mesh is not None and num_episodes % mesh.size == 0:
        states = jax.lax.with_sharding_constraint(states, jax.tree.map(lambda _: split_along(mesh, 0), states))
    zeros = jnp.zeros(num_episodes)
    outcome = _Outcome(jnp.zeros(num_episodes, bool), zeros, zeros, zeros, zeros, jnp.zeros(num_episodes, bool))
    action_keys = jax.random.split(jax.random.fold_in(rng, 1), env.config.max_steps)
    starting = jnp.arange(env.config.max_steps + 1) == 0  # the first step only resets
    action_keys = jnp.concatenate([action_keys[:1], action_keys])  # its actions are ignored
    # The last LOOP_WINDOW setpoints of each episode: a greedy policy that comes back to a
    # setpoint it held a few steps before is going round in a loop.
    recent = jnp.zeros((num_episodes, LOOP_WINDOW, 3), states.setpoint.dtype)
    if values is None:
        epsilon = 1.0

    def body(carry, inputs):
        key, start = inputs
        states, finished, episode_return, outcome, recent, start_position = carry
        scores = jnp.zeros((num_episodes, env.num_actions)) if values is None else values(params, states.obs)
        actions = epsilon_greedy(scores, jax.random.split(key), epsilon)
        nxt = jax.vmap(env.step)(states, actions)
        episode_return = episode_return + jnp.where(finished, 0.0, nxt.reward)
        newly = nxt.done & ~finished
        revisit = jnp.any(jnp.all(jnp.abs(recent - nxt.setpoint[:, None, :]) < 1e-5, axis=-1), axis=-1)
        ended = _Outcome(
            success=nxt.terminated,
            length=nxt.step_count.astype(jnp.float32),
            episode_return=episode_return,
            final_distance_mm=nxt.distance_mm,
            final_angle_deg=nxt.angle_error_deg,
            looped=~nxt.terminated & revisit,
        )
        outcome = jax.tree.map(lambda new, old: jnp.where(newly, new, old), ended, outcome)
        shifted = jnp.concatenate([recent[:, 1:], nxt.setpoint[:, None, :]], axis=1)
        recent = jnp.where((finished | nxt.done)[:, None, None], recent, shifted)
        recent = jnp.where(start, jnp.repeat(nxt.setpoint[:, None, :], LOOP_WINDOW, axis=1), recent)
        start_position = jnp.where(start, nxt.position, start_position)
        return (nxt, finished | nxt.done, episode_return, outcome, recent, start_position), None

    carry = (states, jnp.zeros(num_episodes, bool), zeros, outcome, recent, states.position)
    (_, _, _, outcome, _, start_position), _ = jax.lax.scan(body, carry, (action_keys, starting))
    return EvalResult(position=start_position, **outcome._asdict())


class Evaluator:
    """`run_episodes` of one env and one policy's `values`, compiled once per number of episodes:
    every `epsilon` and all params of one structure run the same program."""

    def __init__(self, env, values: Callable, mesh: Mesh | None = None):
        self.env, self.values, self.mesh = env, values, mesh
        self.compiled: dict = {}
        """num_episodes -> the compiled evaluation of the policy."""
        self.pending: dict[int, concurrent.futures.Future] = {}
        """num_episodes -> the future of its compilation ahead of time (`Trainer.compile`)."""
        self._random: dict = {}  # num_episodes -> the compiled evaluation of the random policy

    def jitted(self, num_episodes: int, random: bool = False):
        """`run_episodes` jitted as a function of `(params, rng, epsilon)`."""
        values = None if random else self.values
        return jax.jit(functools.partial(run_episodes, self.env, values, num_episodes=num_episodes, mesh=self.mesh))

    def compiling(self, num_episodes: int) -> bool:
        """The evaluation of `num_episodes` compiles ahead of time and is not done yet:
        `evaluate` would wait for it."""
        future = self.pending.get(num_episodes)
        return future is not None and not future.done()

    def evaluate(self, params, seed: int, num_episodes: int, epsilon: float = 0.0) -> EvalResult:
        """The policy on `num_episodes` fresh episodes (each runs to its end): greedy, or with
        probability `epsilon` a uniformly random action instead (1: the random policy). The
        start states depend on `seed` alone. `params` None: the uniformly random policy,
        without the network (a program of its own)."""
        rng = jax.random.PRNGKey(seed)
        epsilon = jnp.asarray(epsilon, jnp.float32)
        if params is None:
            programs, name = self._random, f"evaluate-{num_episodes}-random"
        else:
            programs, name = self.compiled, f"evaluate-{num_episodes}"
            if num_episodes in self.pending:
                self.compiled[num_episodes] = self.pending.pop(num_episodes).result()
                barrier(f"{name} compiled")
        if num_episodes not in programs:
            jitted = self.jitted(num_episodes, random=params is None)
            programs[num_episodes] = ready_everywhere(jitted, name, params, rng, epsilon)
        return programs[num_episodes](params, rng, epsilon)


def random_policy_success(evaluator, seed: int, num_episodes: int, params=None) -> float:
    """Success rate of the uniformly random policy on fresh episodes (the baseline).

    `evaluator`: an `Evaluator`, or anything with its `evaluate` (a `Trainer`). With `params`
    (any of its policy's: they choose no action) it runs the evaluation with epsilon 1, so an
    evaluation of `num_episodes` already compiled serves; without, the random policy's own program.
    """
    result = evaluator.evaluate(params, seed, num_episodes, epsilon=1.0)
    return float(np.mean(to_host(result.success)))
