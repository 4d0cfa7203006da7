"""The training loop: jitted epochs of batched rollouts and Double DQN updates.

`Trainer(config)` builds the pure functions; `init(key) -> TrainState` and
`epoch(TrainState) -> (TrainState, EpochLog)` never return to Python inside an epoch: the
rollout is a `lax.scan` over env steps, the updates a `lax.scan` over gradient steps, and
epsilon and the target update live in the graph. The epoch is two compiled programs, the
rollout and the updates, which XLA compiles in parallel. Envs, their replay columns and the
batch are sharded over all devices along the env axis (every process's, after `jax.distributed.initialize`);
the networks are replicated, and the loss, a mean over the sharded batch, makes XLA average the
gradients across devices. `Trainer.to_host` brings sharded results to every process.
"""

from __future__ import annotations

import concurrent.futures
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax._src import distributed as jax_distributed  # the coordination client: no public barrier
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_peg import make_env
from mjx_peg.env import State
from train.augment import random_shift
from train.auxiliary import AUX_SIZE, auxiliary_targets
from train.config import TrainConfig
from train.losses import ddqn_loss, learning_rewards
from train.networks import QNetwork
from train.replay import FrameReplay, Item, ReplayState


@struct.dataclass
class TrainState:
    params: dict
    target_params: dict
    opt_state: optax.OptState
    env_state: State  # batched over num_envs
    replay: ReplayState
    episode_return: jax.Array  # (num_envs,) return so far of each env's current episode
    rng: jax.Array  # uint32 (2,)
    env_steps: jax.Array  # int32, all envs together
    grad_steps: jax.Array  # int32
    epoch: jax.Array  # int32, epochs completed


@struct.dataclass
class EpochLog:
    """What an epoch reports; per-step arrays are (rollout_steps, num_envs)."""

    finished: jax.Array  # an episode ended at this step
    episode_return: jax.Array  # its return (Eq. 1 units), valid where finished
    episode_length: jax.Array
    success: jax.Array
    position: jax.Array
    loss: jax.Array  # mean loss of the epoch's gradient steps (nan before learning starts)
    q_mean: jax.Array
    epsilon: jax.Array
    learning: jax.Array  # gradient steps ran this epoch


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


class Trainer:
    """Double DQN on batched MJX envs; see the module docstring."""

    def __init__(self, config: TrainConfig, devices=None):
        self.config = config
        self.env = make_env(config.env)
        self.aux_size = AUX_SIZE if config.aux_weight > 0 else 0
        self.network = QNetwork(config.network, self.env.num_actions, aux_outputs=self.aux_size)
        devices = list(devices if devices is not None else jax.devices())
        if config.num_envs % len(devices):
            raise ValueError(f"num_envs: {config.num_envs} is not divisible by the {len(devices)} devices")
        if config.batch_size % len(devices):
            raise ValueError(f"batch_size: {config.batch_size} is not divisible by the {len(devices)} devices")
        self.mesh = Mesh(np.array(devices), ("data",))
        render = config.env.render
        self.replay = FrameReplay(
            capacity=config.buffer_size,
            num_envs=config.num_envs,
            frame_shape=(render.image_size, render.image_size),
            frame_stack=render.frame_stack,
            n_step=config.n_step,
            gamma=config.gamma,
            aux_size=self.aux_size,
        )
        self.optimizer = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))
        self.epsilon = optax.linear_schedule(config.epsilon_start, config.epsilon_end, config.epsilon_decay_steps)
        self._init_compiled = None
        self._collect = None  # the epoch's two compiled halves
        self._learn_half = None
        self._evaluate = {}  # num_episodes -> jitted evaluation
        self._pending_evaluate = {}  # num_episodes -> future of its compilation (compile ahead)

    # ---------------------------------------------------------------------------------
    # Sharding
    # ---------------------------------------------------------------------------------
    @staticmethod
    def to_host(tree):
        """A pytree of (possibly sharded, possibly other processes') arrays as numpy, on every process."""
        return jax.tree.map(lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True)), tree)

    def _sharding(self, axis: int | None):
        if axis is None:
            return NamedSharding(self.mesh, PartitionSpec())
        return NamedSharding(self.mesh, PartitionSpec(*([None] * axis), "data"))

    def state_shardings(self, state: TrainState):
        """Env-axis sharding for envs and replay, replication for everything else."""
        replicated = self._sharding(None)
        return TrainState(
            params=jax.tree.map(lambda _: replicated, state.params),
            target_params=jax.tree.map(lambda _: replicated, state.target_params),
            opt_state=jax.tree.map(lambda _: replicated, state.opt_state),
            env_state=jax.tree.map(lambda _: self._sharding(0), state.env_state),
            replay=ReplayState(
                items=jax.tree.map(lambda _: self._sharding(1), state.replay.items),
                write_index=replicated,
                count=replicated,
            ),
            episode_return=self._sharding(0),
            rng=replicated,
            env_steps=replicated,
            grad_steps=replicated,
            epoch=replicated,
        )

    def abstract_state(self, state: TrainState) -> TrainState:
        """Shapes, dtypes and `state_shardings` of a state (arrays or shapes): what
        `RunCheckpoints.restore` and ahead-of-time lowering take."""
        return jax.tree.map(
            lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), state, self.state_shardings(state)
        )

    # ---------------------------------------------------------------------------------
    # Pure functions
    # ---------------------------------------------------------------------------------
    def _init(self, rng):
        cfg = self.config
        rng, k_net, k_env = jax.random.split(rng, 3)
        env_state = self.env.batch_reset(k_env, cfg.num_envs)
        params = self.network.init(k_net, env_state.obs[:1], with_aux=self.aux_size > 0)
        return TrainState(
            params=params,
            target_params=params,
            opt_state=self.optimizer.init(params),
            env_state=env_state,
            replay=self.replay.init(),
            episode_return=jnp.zeros(cfg.num_envs),
            rng=rng,
            env_steps=jnp.zeros((), jnp.int32),
            grad_steps=jnp.zeros((), jnp.int32),
            epoch=jnp.zeros((), jnp.int32),
        )

    def init(self, seed: int | None = None) -> TrainState:
        """The initial training state, placed on the devices."""
        rng = jax.random.PRNGKey(self.config.seed if seed is None else seed)
        if self._init_compiled is None:
            jitted = self._jit_init(jax.eval_shape(self._init, rng))
            self._init_compiled = _ready_everywhere(jitted, "init", rng)
        return self._init_compiled(rng)

    def initial_shapes(self) -> TrainState:
        """The shapes and dtypes of `init`'s state, traced without compiling (`jax.eval_shape`)."""
        return jax.eval_shape(self._init, jax.random.PRNGKey(self.config.seed))

    def _jit_init(self, shapes):
        return jax.jit(self._init, out_shardings=self.state_shardings(shapes))

    def _jit_half(self, half, state):
        """A half of the epoch (`_collect_fn`, `_learn_fn`), jitted to keep the state's layout."""
        return jax.jit(half, out_shardings=(self.state_shardings(state), None), donate_argnums=0)

    def lower_epoch(self, state: TrainState) -> dict[str, jax.stages.Lowered]:
        """The epoch's two programs, `{"collect": ..., "learn": ...}`, jitted as `epoch` jits them
        and lowered for a state (arrays or shapes, e.g. `initial_shapes()`): `.compile()` one for
        its `memory_analysis()` or its cost."""
        halves = {"collect": self._collect_fn, "learn": self._learn_fn}
        return {name: self._jit_half(half, state).lower(state) for name, half in halves.items()}

    def _jit_evaluate(self, num_episodes: int):
        return jax.jit(functools.partial(self._evaluate_fn, num_episodes=num_episodes))

    def compile(self, eval_episodes: int | None = None, workers: int = 4) -> dict[str, float]:
        """Compiles `init`, the epoch's two halves and `evaluate` ahead of time, up to `workers` at once.

        Tracing is sequential (Python); each program's XLA compilation starts in a thread as soon
        as it is traced, so it overlaps the tracing of the next. The env's half ("collect")
        takes longest and goes first. Returns once `init` and the epoch ("collect", "learn")
        are compiled, with the seconds each compilation took ("lower": tracing): training can
        start while the evaluation compiles. The first `evaluate` of `eval_episodes` waits for
        it, and its seconds join the returned dict when it is done. The calls then run without
        compiling, for a state made by `init` (or restored with `state_shardings`).
        """
        eval_episodes = eval_episodes or self.config.eval_envs
        rng = jax.random.PRNGKey(self.config.seed)
        seconds = {"lower": 0.0}

        def compile_one(name, lowered):
            tick = time.perf_counter()
            compiled = lowered.compile()
            seconds[name] = time.perf_counter() - tick
            return compiled

        pool = concurrent.futures.ThreadPoolExecutor(max(1, workers))
        futures = {}

        def lower_and_submit(name, lower):
            tick = time.perf_counter()
            lowered = lower()
            seconds["lower"] += time.perf_counter() - tick
            futures[name] = pool.submit(compile_one, name, lowered)

        tick = time.perf_counter()
        shapes = jax.eval_shape(self._init, rng)
        abstract = self.abstract_state(shapes)
        seconds["lower"] += time.perf_counter() - tick
        evaluate_name = f"evaluate-{eval_episodes}"
        lower_and_submit("collect", lambda: self._jit_half(self._collect_fn, shapes).lower(abstract))
        lower_and_submit("learn", lambda: self._jit_half(self._learn_fn, shapes).lower(abstract))
        lower_and_submit("init", lambda: self._jit_init(shapes).lower(rng))
        epsilon = jax.ShapeDtypeStruct((), jnp.float32)
        lower_and_submit(evaluate_name, lambda: self._jit_evaluate(eval_episodes).lower(abstract.params, rng, epsilon))
        pool.shutdown(wait=False)
        self._init_compiled = futures["init"].result()
        self._collect = futures["collect"].result()
        self._learn_half = futures["learn"].result()
        self._pending_evaluate[eval_episodes] = futures[evaluate_name]
        _barrier("compiled ahead")
        return seconds

    def _rollout_step(self, carry, _):
        state, replay, episode_return, rng, env_steps, params = carry
        rng, k_random, k_explore = jax.random.split(rng, 3)
        num_envs = self.config.num_envs
        q = self.network.apply(params, state.obs)  # (num_envs, num_actions)
        epsilon = self.epsilon(env_steps)
        random_actions = jax.random.randint(k_random, (num_envs,), 0, self.env.num_actions)
        explore = jax.random.uniform(k_explore, (num_envs,)) < epsilon
        actions = jnp.where(explore, random_actions, jnp.argmax(q, axis=-1)).astype(jnp.int32)
        next_state = jax.vmap(self.env.step)(state, actions)
        wall_switch = (next_state.grasp_side != state.grasp_side) & (
            next_state.distance_mm <= self.config.env.d_threshold_mm
        )
        reward = learning_rewards(
            self.config,
            next_state.reward,
            wall_switch,
            state.distance_mm - next_state.distance_mm,
            state.angle_error_deg - next_state.angle_error_deg,
            next_state.terminated,
        )
        item = Item(
            frame=state.obs[..., -1],
            step_count=state.step_count,
            action=actions,
            reward=reward,
            terminated=next_state.terminated,
            is_reset=state.done,
            aux=auxiliary_targets(self.env, state) if self.aux_size else jnp.zeros((num_envs, 0), jnp.float32),
        )
        replay = self.replay.add(replay, item)
        episode_return = jnp.where(state.done, 0.0, episode_return) + next_state.reward
        log = dict(
            finished=next_state.done,
            episode_return=episode_return,
            episode_length=next_state.step_count,
            success=next_state.terminated,
            position=next_state.position,
        )
        carry = (next_state, replay, episode_return, rng, env_steps + num_envs, params)
        return carry, log

    def _loss(self, params, target_params, batch, rng):
        cfg = self.config
        k_obs, k_next = jax.random.split(rng)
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

    def _update(self, carry, _):
        cfg = self.config
        params, target_params, opt_state, rng, grad_steps, replay = carry
        rng, k_sample, k_augment = jax.random.split(rng, 3)
        batch = self.replay.sample(replay, k_sample, cfg.batch_size)
        batch = jax.lax.with_sharding_constraint(batch, jax.tree.map(lambda _: self._sharding(0), batch))
        (loss, q_mean), grads = jax.value_and_grad(self._loss, has_aux=True)(params, target_params, batch, k_augment)
        updates, opt_state = self.optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        grad_steps = grad_steps + 1
        if cfg.target_update == "hard":
            target_params = optax.periodic_update(params, target_params, grad_steps, cfg.target_period)
        else:
            target_params = optax.incremental_update(params, target_params, cfg.polyak_tau)
        return (params, target_params, opt_state, rng, grad_steps, replay), (loss, q_mean)

    def learn(self, params, target_params, opt_state, grad_steps, replay: ReplayState, rng):
        """An epoch's `updates_per_epoch` gradient steps on batches sampled from `replay`:
        `((params, target_params, opt_state, grad_steps), mean loss, mean Q)` (pure; what the
        epoch's second half runs once the replay can feed it)."""
        carry = (params, target_params, opt_state, rng, grad_steps, replay)
        carry, (losses, q_means) = jax.lax.scan(self._update, carry, None, length=self.config.updates_per_epoch)
        params, target_params, opt_state, _, grad_steps, _ = carry
        return (params, target_params, opt_state, grad_steps), jnp.mean(losses), jnp.mean(q_means)

    def _collect_fn(self, ts: TrainState):
        """The epoch's first half: `rollout_steps` steps of every env, into the replay."""
        carry = (ts.env_state, ts.replay, ts.episode_return, ts.rng, ts.env_steps, ts.params)
        carry, logs = jax.lax.scan(self._rollout_step, carry, None, length=self.config.rollout_steps)
        env_state, replay, episode_return, rng, env_steps, _ = carry
        ts = ts.replace(env_state=env_state, replay=replay, episode_return=episode_return, rng=rng, env_steps=env_steps)
        return ts, logs

    def _learn_fn(self, ts: TrainState):
        """The epoch's second half: its gradient steps, once the replay can feed them."""
        cfg = self.config
        rng, k_update = jax.random.split(ts.rng)
        learning = (ts.env_steps >= cfg.learning_starts) & (self.replay.num_transitions(ts.replay) >= cfg.batch_size)

        def learn(args):
            return self.learn(*args, ts.replay, k_update)

        def wait(args):
            return args, jnp.array(jnp.nan, jnp.float32), jnp.array(jnp.nan, jnp.float32)

        (params, target_params, opt_state, grad_steps), loss, q_mean = jax.lax.cond(
            learning, learn, wait, (ts.params, ts.target_params, ts.opt_state, ts.grad_steps)
        )
        ts = ts.replace(
            params=params,
            target_params=target_params,
            opt_state=opt_state,
            rng=rng,
            grad_steps=grad_steps,
            epoch=ts.epoch + 1,
        )
        return ts, dict(loss=loss, q_mean=q_mean, epsilon=self.epsilon(ts.env_steps), learning=learning)

    def _epoch_fn(self, ts: TrainState):
        """One epoch as one program: what `epoch` computes with two (the tests' reference)."""
        ts, rollout_logs = self._collect_fn(ts)
        ts, learn_logs = self._learn_fn(ts)
        return ts, EpochLog(**learn_logs, **rollout_logs)

    def epoch(self, ts: TrainState) -> tuple[TrainState, EpochLog]:
        """One epoch: `rollout_steps` steps of every env, then the epoch's gradient steps.

        The halves are two programs, so XLA compiles them in parallel. Compiled on their own on
        one H100, both took 19.1 s, against 24.4 s for the epoch as one program. In a run,
        beside the init and evaluation compilations, the gain was within the spread between
        hosts (docs/benchmarks.md).
        """
        if self._collect is None:
            self._collect = _ready_everywhere(self._jit_half(self._collect_fn, ts), "collect", ts)
        ts, rollout_logs = self._collect(ts)
        if self._learn_half is None:
            self._learn_half = _ready_everywhere(self._jit_half(self._learn_fn, ts), "learn", ts)
        ts, learn_logs = self._learn_half(ts)
        return ts, EpochLog(**learn_logs, **rollout_logs)

    # ---------------------------------------------------------------------------------
    # Evaluation
    # ---------------------------------------------------------------------------------
    def _evaluate_fn(self, params, rng, epsilon, num_episodes: int) -> EvalResult:
        env = self.env
        states = env.batch_reset(rng, num_episodes)
        if num_episodes % self.mesh.size == 0:  # the episodes spread over the devices
            states = jax.lax.with_sharding_constraint(states, jax.tree.map(lambda _: self._sharding(0), states))
        start_position = states.position
        zeros = jnp.zeros(num_episodes)
        result = (jnp.zeros(num_episodes, bool), zeros, zeros, zeros, zeros, jnp.zeros(num_episodes, bool))
        action_keys = jax.random.split(jax.random.fold_in(rng, 1), self.config.env.max_steps)
        # The last LOOP_WINDOW setpoints of each episode: a greedy policy that comes back to a
        # setpoint it held a few steps before is going round in a loop.
        recent = jnp.repeat(states.setpoint[:, None, :], LOOP_WINDOW, axis=1)

        def body(carry, key):
            states, finished, episode_return, result, recent = carry
            k_random, k_explore = jax.random.split(key)
            greedy = jnp.argmax(self.network.apply(params, states.obs), axis=-1)
            random_actions = jax.random.randint(k_random, (num_episodes,), 0, env.num_actions)
            explore = jax.random.uniform(k_explore, (num_episodes,)) < epsilon
            actions = jnp.where(explore, random_actions, greedy).astype(jnp.int32)
            nxt = jax.vmap(env.step)(states, actions)
            episode_return = episode_return + jnp.where(finished, 0.0, nxt.reward)
            newly = nxt.done & ~finished
            revisit = jnp.any(jnp.all(jnp.abs(recent - nxt.setpoint[:, None, :]) < 1e-5, axis=-1), axis=-1)
            outcome = (
                nxt.terminated,
                nxt.step_count.astype(jnp.float32),
                episode_return,
                nxt.distance_mm,
                nxt.angle_error_deg,
                ~nxt.terminated & revisit,
            )
            result = tuple(jnp.where(newly, new, old) for new, old in zip(outcome, result, strict=True))
            shifted = jnp.concatenate([recent[:, 1:], nxt.setpoint[:, None, :]], axis=1)
            recent = jnp.where((finished | nxt.done)[:, None, None], recent, shifted)
            return (nxt, finished | nxt.done, episode_return, result, recent), None

        carry = (states, jnp.zeros(num_episodes, bool), zeros, result, recent)
        (_, _, _, result, _), _ = jax.lax.scan(body, carry, action_keys)
        success, length, episode_return, distance, angle, looped = result
        return EvalResult(success, length, episode_return, distance, angle, start_position, looped)

    def evaluation_compiling(self, num_episodes: int | None = None) -> bool:
        """`compile` left the evaluation of `num_episodes` compiling in the background, and it is
        not done yet: `evaluate` would wait for it."""
        future = self._pending_evaluate.get(num_episodes or self.config.eval_envs)
        return future is not None and not future.done()

    def evaluate(self, params, seed: int, num_episodes: int | None = None, epsilon: float = 0.0) -> EvalResult:
        """The policy on `num_episodes` fresh episodes (each runs to its end): greedy, or with
        probability `epsilon` a uniformly random action instead (1: the random policy). One
        compiled program per `num_episodes` serves every epsilon; the start states depend on
        `seed` alone."""
        num_episodes = num_episodes or self.config.eval_envs
        rng = jax.random.PRNGKey(seed)
        epsilon = jnp.asarray(epsilon, jnp.float32)
        if num_episodes in self._pending_evaluate:
            self._evaluate[num_episodes] = self._pending_evaluate.pop(num_episodes).result()
            _barrier(f"evaluate-{num_episodes} compiled")
        if num_episodes not in self._evaluate:
            evaluate = self._jit_evaluate(num_episodes)
            self._evaluate[num_episodes] = _ready_everywhere(evaluate, f"evaluate-{num_episodes}", params, rng, epsilon)
        return self._evaluate[num_episodes](params, rng, epsilon)


LOOP_WINDOW = 8
"""Setpoints an evaluation remembers per episode to tell a failure that loops (`EvalResult.looped`)."""

_BARRIER_TIMEOUT_MS = 30 * 60 * 1000


def _ready_everywhere(jitted, name: str, *args):
    """`jitted`, compiled for `args`; with several processes, only once every process has compiled it.

    A process's first collective waits about 30 s for its peers (gloo on CPU) before it fails,
    and compiling an epoch can take longer on a loaded host: compiling ahead of time and then
    meeting at the coordination service's barrier (not a collective: it waits up to 30 min)
    lets the slowest compile finish first. One process: `jitted` as is.
    """
    if jax.process_count() == 1:
        return jitted
    compiled = jitted.lower(*args).compile()
    _barrier(f"{name} compiled")
    return compiled


def _barrier(name: str) -> None:
    """With several processes, waits at the coordination service's barrier `name`."""
    if jax.process_count() > 1:
        client = jax_distributed.global_state.client
        client.wait_at_barrier(f"mjx-peg train: {name}", timeout_in_ms=_BARRIER_TIMEOUT_MS)


def random_policy_success(trainer: Trainer, seed: int, num_episodes: int, params=None) -> float:
    """Success rate of the uniformly random policy on fresh episodes (the baseline).

    Runs `trainer.evaluate` with epsilon 1, so an evaluation of `num_episodes` already compiled
    serves; `params` (any of the network's, e.g. the trained ones) only fill its argument.
    """
    if params is None:
        render = trainer.config.env.render
        obs = jnp.zeros((1, render.image_size, render.image_size, render.frame_stack), jnp.uint8)
        params = trainer.network.init(jax.random.PRNGKey(0), obs)
    result = trainer.evaluate(params, seed, num_episodes, epsilon=1.0)
    return float(np.mean(trainer.to_host(result.success)))
