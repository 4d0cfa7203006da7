"""The training machinery: jitted epochs of batched rollouts and an algorithm's updates.

`Trainer(config)` builds the pure functions around an algorithm (`train.algorithm`: Double
DQN, `train.ddqn.DDQN`, unless another is given); `init(key) -> TrainState` and
`epoch(TrainState) -> (TrainState, EpochLog)` never return to Python inside an epoch: the
rollout is a `lax.scan` over env steps, the updates a `lax.scan` over gradient steps, and
epsilon and the algorithm's update live in the graph. The epoch is two compiled programs, the
rollout and the updates, which XLA compiles in parallel. The host picks the second from the
epoch's env steps (`TrainConfig.learns_after`), so no program waits for a device value; the
epochs before learning starts run a small program that only counts the epoch (while the
updates may still compile). Envs,
their replay columns and the batch are sharded over all devices along the env axis
(`train.sharding`); the learner's state is replicated, and a loss that is a mean over the
sharded batch makes XLA average the gradients across devices. `Trainer.to_host` brings sharded results to every process.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from mjx_peg import make_env
from mjx_peg.env import State
from train.algorithm import Algorithm
from train.auxiliary import auxiliary_targets
from train.config import TrainConfig
from train.ddqn import DDQN
from train.evaluation import EvalResult, Evaluator
from train.losses import learning_rewards
from train.program_store import CompiledProgram, ProgramStore, StoredProgram
from train.replay import FrameReplay, Item, ReplayState
from train.sharding import barrier, data_mesh, ready_everywhere, split_along, to_host


class _ReadsThrough:
    """A dataclass whose field named `_through` lends it its fields: `x.name` is
    `x.<_through>.name` where `x` has no `name`, and `x.replace(name=...)` replaces it there."""

    _through: ClassVar[str]

    def __getattr__(self, name: str):
        inner = self.__dict__.get(self._through)  # absent while copy and pickle rebuild the object
        if inner is not None and not name.startswith("_") and hasattr(inner, name):
            return getattr(inner, name)
        raise AttributeError(f"{type(self).__name__!r} object (nor its {self._through}) has no attribute {name!r}")

    def replace(self, **updates):
        """A copy with `updates` (fields of its own or of the field it reads through)."""
        inner = {name: updates.pop(name) for name in list(updates) if name not in self.__dataclass_fields__}
        if inner:
            through = getattr(self, self._through)
            replace = through._replace if hasattr(through, "_replace") else through.replace  # a NamedTuple or not
            updates[self._through] = replace(**inner)
        return dataclasses.replace(self, **updates)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrainState(_ReadsThrough):
    """The whole training state; the learner's fields read as its own (`state.params`)."""

    learner: Any  # the algorithm's state (`Algorithm.init`), e.g. `train.ddqn.DDQNState`
    env_state: State  # batched over num_envs
    replay: ReplayState
    episode_return: jax.Array  # (num_envs,) return so far of each env's current episode
    rng: jax.Array  # uint32 (2,)
    env_steps: jax.Array  # int32, all envs together
    epoch: jax.Array  # int32, epochs completed
    _through: ClassVar[str] = "learner"


class RolloutLog(NamedTuple):
    """What each rollout step reports, per env."""

    finished: jax.Array  # an episode ended at this step
    episode_return: jax.Array  # its return (Eq. 1 units), valid where finished
    episode_length: jax.Array
    success: jax.Array
    position: jax.Array


class LearnLog(NamedTuple):
    """What the epoch's gradient steps report."""

    metrics: NamedTuple  # the algorithm's update metrics, each the mean of the epoch's gradient steps
    epsilon: jax.Array  # the rollout's at the epoch's last env step
    learning: jax.Array  # gradient steps ran this epoch


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EpochLog(_ReadsThrough):
    """What an epoch reports; per-step arrays are (rollout_steps, num_envs). The metrics read
    as its own fields (`log.loss`)."""

    finished: jax.Array  # an episode ended at this step
    episode_return: jax.Array  # its return (Eq. 1 units), valid where finished
    episode_length: jax.Array
    success: jax.Array
    position: jax.Array
    metrics: NamedTuple  # the algorithm's (DDQN: loss, q_mean), means over the epoch's gradient steps (nan: none ran)
    epsilon: jax.Array
    learning: jax.Array  # gradient steps ran this epoch
    _through: ClassVar[str] = "metrics"


class _Rollout(NamedTuple):
    """The carry of the rollout's scan over env steps."""

    env_state: State
    replay: ReplayState
    episode_return: jax.Array
    rng: jax.Array
    env_steps: jax.Array
    params: Any  # the acting policy's


class _Updates(NamedTuple):
    """The carry of the scan over gradient steps."""

    learner: Any
    replay: ReplayState
    rng: jax.Array


class Trainer:
    """An algorithm (Double DQN by default) trained on batched MJX envs; see the module docstring."""

    def __init__(self, config: TrainConfig, devices=None, algorithm: Algorithm | None = None):
        self.config = config
        self.env = make_env(config.env)
        self._default_algorithm = algorithm is None
        if algorithm is None:
            algorithm = DDQN.from_config(config, self.env.num_actions, self.env.observation_shape)
        self.algorithm = algorithm
        devices = list(devices if devices is not None else jax.devices())
        if config.num_envs % len(devices):
            raise ValueError(f"num_envs: {config.num_envs} is not divisible by the {len(devices)} devices")
        if config.batch_size % len(devices):
            raise ValueError(f"batch_size: {config.batch_size} is not divisible by the {len(devices)} devices")
        self.mesh = data_mesh(devices)
        *frame_shape, frame_stack = self.env.observation_shape
        self.replay = FrameReplay(
            capacity=config.buffer_size,
            num_envs=config.num_envs,
            frame_shape=tuple(frame_shape),
            frame_stack=frame_stack,
            n_step=config.n_step,
            gamma=config.gamma,
            aux_size=self.aux_size,
        )
        self.evaluator = Evaluator(self.env, algorithm.action_values, self.mesh)
        """The greedy evaluations (`train.evaluation`), on the trainer's devices."""
        self._init_compiled = None
        self._collect = None  # the epoch's two compiled halves
        self._learn_half = None
        self._learn_pending: concurrent.futures.Future | None = None  # learn, compiling ahead of time
        self._idle_half = None  # the learn half of an epoch before learning starts
        self._metric_shapes = None  # of `learn`'s metrics, recorded when it is traced
        self.compile_timeline: dict[str, tuple[float, float | None]] = {}
        """For each program `compile` compiles: the `time.perf_counter()` at which its tracing or
        loading ended (it then waits for a free worker, if need be, and compiles) and at which its
        compilation ended (None until then)."""

    @property
    def aux_size(self) -> int:
        return self.algorithm.aux_size

    @property
    def epsilon(self):
        """The rollout's exploration rate after so many env steps (the algorithm's)."""
        return self.algorithm.epsilon

    @property
    def network(self):
        """The algorithm's network (Double DQN's Q-network)."""
        return self.algorithm.network

    @property
    def optimizer(self):
        """The algorithm's optimizer (Double DQN's)."""
        return self.algorithm.optimizer

    # ---------------------------------------------------------------------------------
    # Sharding
    # ---------------------------------------------------------------------------------
    to_host = staticmethod(to_host)

    def _sharding(self, axis: int | None):
        return split_along(self.mesh, axis)

    def state_shardings(self, state: TrainState):
        """Env-axis sharding for envs and replay, replication for everything else."""
        replicated = self._sharding(None)
        return TrainState(
            learner=jax.tree.map(lambda _: replicated, state.learner),
            env_state=jax.tree.map(lambda _: self._sharding(0), state.env_state),
            replay=ReplayState(
                items=jax.tree.map(lambda _: self._sharding(1), state.replay.items),
                write_index=replicated,
                count=replicated,
            ),
            episode_return=self._sharding(0),
            rng=replicated,
            env_steps=replicated,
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
        rng, k_learner, k_env = jax.random.split(rng, 3)
        # Finished episodes: the first env step resets them, so this program has no reset.
        env_state = self.env.batch_finished(k_env, cfg.num_envs)
        return TrainState(
            learner=self.algorithm.init(k_learner),
            env_state=env_state,
            replay=self.replay.init(),
            episode_return=jnp.zeros(cfg.num_envs),
            rng=rng,
            env_steps=jnp.zeros((), jnp.int32),
            epoch=jnp.zeros((), jnp.int32),
        )

    def init(self, seed: int | None = None) -> TrainState:
        """The initial training state, placed on the devices. Its envs' episodes are finished
        (`PegTransferEnv.finished`): the first env step of the first epoch starts each."""
        rng = jax.random.PRNGKey(self.config.seed if seed is None else seed)
        if self._init_compiled is None:
            jitted = self._jit_init(jax.eval_shape(self._init, rng))
            self._init_compiled = ready_everywhere(jitted, "init", rng)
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

    def compile(
        self,
        eval_episodes: int | None = None,
        workers: int = 4,
        store: ProgramStore | None = None,
        evaluation_first: bool | None = None,
    ) -> dict[str, float]:
        """Compiles `init`, the epoch's two halves, "idle" and `evaluate` ahead of time, up to `workers` at once.

        Tracing is sequential (Python); each program's XLA compilation starts in a thread as soon
        as it is traced, so it overlaps the tracing of the next. The env's half ("collect") takes
        longest of the three that training needs and goes first of them. On a GPU the evaluation
        goes before them all: it compiles longest (the env and the network in one loop, with
        a greedy policy's bookkeeping), and training reaches its first evaluations within
        seconds, so they wait for its program.
        On a CPU it goes last: its first evaluation is minutes away, and the compilations share
        the CPU's few cores with each other. `evaluation_first` overrides that choice.
        Returns once `init`, "collect" and "idle" (the learn half of an epoch before
        `learning_starts`, which only counts the epoch) are compiled, with
        the seconds each compilation took ("lower": tracing): training starts while "learn" and
        the evaluation compile. The first `epoch` that learns waits for "learn", the first
        `evaluate` of `eval_episodes` for its program, and their seconds join the returned dict
        when they are done. The calls then run without compiling, for a state made by `init`
        (or restored with `state_shardings`).

        With a `store` (`train.program_store`), on one device of one process and the config's own
        algorithm, the programs are traced once for every run of the same code and config: a
        program the store holds is loaded instead of traced ("lower" is then loading), and one it
        lacks is traced, exported and stored. Elsewhere `store` is not used.
        """
        eval_episodes = eval_episodes or self.config.eval_envs
        store = store if store is not None and self._can_store else None
        rng = jax.random.PRNGKey(self.config.seed)
        seconds = {"lower": 0.0}
        pool = concurrent.futures.ThreadPoolExecutor(max(1, workers))
        futures = {}

        def compile_one(name, lowered, program):
            tick = time.perf_counter()
            compiled = lowered.compile()
            done = time.perf_counter()
            seconds[name] = done - tick
            self.compile_timeline[name] = (self.compile_timeline[name][0], done)
            return compiled if program is None else CompiledProgram(program, compiled)

        def submit(name, fn, jitted, args, donate=False):
            """Lowers `jitted` for `args` (or, through the store, loads or traces `fn`) and
            compiles it in the pool; returns the stored program (None without a store)."""
            tick = time.perf_counter()
            if store is None:
                lowered, program = jitted().lower(*args), None
            else:
                program, _ = store.get_or_trace(name, lambda: StoredProgram.trace(fn, *args))
                lowered = program.lower(donate)
            traced = time.perf_counter()
            seconds["lower"] += traced - tick
            self.compile_timeline[name] = (traced, None)
            futures[name] = pool.submit(compile_one, name, lowered, program)
            return program

        tick = time.perf_counter()
        if store is None:
            shapes = jax.eval_shape(self._init, rng)
        else:  # the stored init's outputs are the state's shapes: a warm start traces nothing
            shapes = submit("init", self._init, None, (rng,)).out_shapes
        abstract = self.abstract_state(shapes)
        seconds["lower"] += time.perf_counter() - tick
        evaluate_name = f"evaluate-{eval_episodes}"
        evaluate = self.evaluator.jitted(eval_episodes)
        evaluate_args = (abstract.learner.params, rng, jax.ShapeDtypeStruct((), jnp.float32))
        if evaluation_first is None:
            evaluation_first = self.mesh.devices.flat[0].platform != "cpu"
        if evaluation_first:
            submit(evaluate_name, evaluate, lambda: evaluate, evaluate_args)
        collect = self._collect_fn
        submit("collect", collect, lambda: self._jit_half(collect, shapes), (abstract,), donate=True)
        if "init" not in futures:
            submit("init", self._init, lambda: self._jit_init(shapes), (rng,))
        submit("learn", self._learn_fn, lambda: self._jit_half(self._learn_fn, shapes), (abstract,), donate=True)
        submit("idle", self._idle_fn, lambda: self._jit_half(self._idle_fn, shapes), (abstract,), donate=True)
        if not evaluation_first:
            submit(evaluate_name, evaluate, lambda: evaluate, evaluate_args)
        pool.shutdown(wait=False)
        self._init_compiled = futures["init"].result()
        self._collect = futures["collect"].result()
        self._idle_half = futures["idle"].result()
        self._learn_half, self._learn_pending = None, futures["learn"]
        self.evaluator.pending[eval_episodes] = futures[evaluate_name]
        barrier("compiled ahead")
        return seconds

    @property
    def _can_store(self) -> bool:
        """Whether `compile` may use a program store: one device, one process, the config's
        own algorithm (whose code the store's key covers)."""
        return self.mesh.size == 1 and jax.process_count() == 1 and self._default_algorithm

    def _rollout_step(self, carry: _Rollout, _) -> tuple[_Rollout, RolloutLog]:
        state = carry.env_state
        keys = jax.random.split(carry.rng, 3)
        rng, act_keys = keys[0], keys[1:]
        num_envs = self.config.num_envs
        epsilon = self.algorithm.epsilon(carry.env_steps)
        actions = self.algorithm.act(carry.params, state.obs, act_keys, epsilon)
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
            aux=auxiliary_targets(state) if self.aux_size else jnp.zeros((num_envs, 0), jnp.float32),
        )
        replay = self.replay.add(carry.replay, item)
        episode_return = jnp.where(state.done, 0.0, carry.episode_return) + next_state.reward
        log = RolloutLog(
            finished=next_state.done,
            episode_return=episode_return,
            episode_length=next_state.step_count,
            success=next_state.terminated,
            position=next_state.position,
        )
        return _Rollout(next_state, replay, episode_return, rng, carry.env_steps + num_envs, carry.params), log

    def _gradient_step(self, carry: _Updates, _):
        """One gradient step of the algorithm on a batch sampled from the replay."""
        rng, k_sample, k_update = jax.random.split(carry.rng, 3)
        batch = self.replay.sample(carry.replay, k_sample, self.config.batch_size)
        batch = jax.lax.with_sharding_constraint(batch, jax.tree.map(lambda _: self._sharding(0), batch))
        learner, metrics = self.algorithm.update(carry.learner, batch, k_update)
        return carry._replace(learner=learner, rng=rng), metrics

    def learn(self, learner, replay: ReplayState, rng):
        """An epoch's `updates_per_epoch` gradient steps on batches sampled from `replay`:
        `(learner, metrics)`, each metric its mean over them (pure; what the epoch's second
        half runs once the replay can feed it)."""
        carry = _Updates(learner, replay, rng)
        carry, metrics = jax.lax.scan(self._gradient_step, carry, None, length=self.config.updates_per_epoch)
        metrics = jax.tree.map(jnp.mean, metrics)
        self._metric_shapes = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype), metrics)
        return carry.learner, metrics

    def _collect_fn(self, ts: TrainState) -> tuple[TrainState, RolloutLog]:
        """The epoch's first half: `rollout_steps` steps of every env, into the replay."""
        carry = _Rollout(ts.env_state, ts.replay, ts.episode_return, ts.rng, ts.env_steps, ts.learner.params)
        carry, logs = jax.lax.scan(self._rollout_step, carry, None, length=self.config.rollout_steps)
        ts = ts.replace(
            env_state=carry.env_state,
            replay=carry.replay,
            episode_return=carry.episode_return,
            rng=carry.rng,
            env_steps=carry.env_steps,
        )
        return ts, logs

    def _learn_fn(self, ts: TrainState, can_learn: bool = True) -> tuple[TrainState, LearnLog]:
        """The epoch's second half: its gradient steps (none without `can_learn`: the learn half
        of the epochs before the replay can feed them, `TrainConfig.learns_after`)."""
        rng, k_update = jax.random.split(ts.rng)
        if can_learn:
            learner, metrics = self.learn(ts.learner, ts.replay, k_update)
        else:
            if self._metric_shapes is None:  # `learn` not traced yet
                jax.eval_shape(self.learn, ts.learner, ts.replay, k_update)
            learner = ts.learner
            metrics = jax.tree.map(lambda m: jnp.full(m.shape, jnp.nan, m.dtype), self._metric_shapes)
        ts = ts.replace(learner=learner, rng=rng, epoch=ts.epoch + 1)
        learning = jnp.asarray(can_learn)
        return ts, LearnLog(metrics=metrics, epsilon=self.algorithm.epsilon(ts.env_steps), learning=learning)

    def _idle_fn(self, ts: TrainState) -> tuple[TrainState, LearnLog]:
        """The learn half of an epoch that ends before the replay can feed the gradient steps:
        what `_learn_fn` computes there (the epoch counted, the key split, no gradient step) in
        a small program that compiles in moments."""
        return self._learn_fn(ts, can_learn=False)

    def _learns(self, ts: TrainState) -> jax.Array:
        """`TrainConfig.learns_after` on the devices, from a collected state's own counters."""
        return (ts.env_steps >= self.config.learning_starts) & (
            self.replay.num_transitions(ts.replay) >= self.config.batch_size
        )

    def _epoch_fn(self, ts: TrainState) -> tuple[TrainState, EpochLog]:
        """One epoch as one program, learning where the devices' counters say so: what `epoch`
        computes with two programs that the host picks (the tests' reference)."""
        ts, rollout_log = self._collect_fn(ts)
        ts, learn_log = jax.lax.cond(self._learns(ts), self._learn_fn, self._idle_fn, ts)
        return ts, EpochLog(**rollout_log._asdict(), **learn_log._asdict())

    def epoch(self, ts: TrainState, env_steps: int | None = None) -> tuple[TrainState, EpochLog]:
        """One epoch: `rollout_steps` steps of every env, then the epoch's gradient steps.

        The halves are two programs, so XLA compiles them in parallel. The host picks the second
        from `env_steps`, the env steps of `ts` (the training loop counts them; None reads them
        from the devices, which waits for the epoch that made `ts`): "learn" if the epoch
        `TrainConfig.learns_after` its rollout, else the small "idle" one, which computes what "learn"
        computes there. The first epoch that learns waits for `compile`'s learn program if it
        is still compiling. Neither program waits for the devices, so epochs queue up behind
        each other.
        """
        if env_steps is None:
            env_steps = int(ts.env_steps)
        if self._collect is None:
            self._collect = ready_everywhere(self._jit_half(self._collect_fn, ts), "collect", ts)
        ts, rollout_log = self._collect(ts)
        ts, learn_log = self._learn_program(ts, self.config.learns_after(env_steps + self.config.steps_per_epoch))(ts)
        return ts, EpochLog(**rollout_log._asdict(), **learn_log._asdict())

    def _learn_program(self, ts: TrainState, learns: bool):
        """The compiled learn half for the collected state `ts`: "learn" if the epoch `learns`
        (waiting for its compile), else "idle"."""
        if not learns:
            if self._idle_half is None:
                self._idle_half = ready_everywhere(self._jit_half(self._idle_fn, ts), "idle", ts)
            return self._idle_half
        if self._learn_half is None and self._learn_pending is not None:
            self._learn_half, self._learn_pending = self._learn_pending.result(), None
            barrier("learn compiled")
        if self._learn_half is None:
            self._learn_half = ready_everywhere(self._jit_half(self._learn_fn, ts), "learn", ts)
        return self._learn_half

    def learn_compiling(self) -> bool:
        """`compile` left the learn program compiling in the background, and it is not done yet:
        the first `epoch` that may learn would wait for it."""
        return self._learn_pending is not None and not self._learn_pending.done()

    # ---------------------------------------------------------------------------------
    # Evaluation
    # ---------------------------------------------------------------------------------
    def evaluation_compiling(self, num_episodes: int | None = None) -> bool:
        """`compile` left the evaluation of `num_episodes` compiling in the background, and it is
        not done yet: `evaluate` would wait for it."""
        return self.evaluator.compiling(num_episodes or self.config.eval_envs)

    def evaluate(self, params, seed: int, num_episodes: int | None = None, epsilon: float = 0.0) -> EvalResult:
        """`Evaluator.evaluate` of the policy `params` (default: `eval_envs` episodes) on the
        trainer's devices: one compiled program per `num_episodes` serves every epsilon."""
        return self.evaluator.evaluate(params, seed, num_episodes or self.config.eval_envs, epsilon)
