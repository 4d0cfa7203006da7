"""FrameReplay: stored bytes, and frame stacks rebuilt exactly as the environment built them.

A numpy stand-in for the env's frame stack and next-step auto-reset (see `mjx_peg.env`) makes
frames whose pixels encode (time, env), with episodes of random lengths, some shorter than the
stack. The replay is fed the way `Trainer._rollout_step` feeds it, and every sampled
transition must equal the stand-in's own observations at that time.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.replay import FrameReplay, Item

NUM_ENVS = 3
STACK = 4
STEPS_PER_ENV = 12
FRAME_SHAPE = (2, 3)


@dataclasses.dataclass
class FakeEnvs:
    """Frame stacks and episode counters of `num_envs` envs with the env's reset rule."""

    num_envs: int
    stack: int
    rng: np.random.Generator
    t: int = 0

    def __post_init__(self):
        self.obs = np.stack([self._fresh(e) for e in range(self.num_envs)])  # (envs, H, W, stack)
        self.step_count = np.zeros(self.num_envs, np.int32)
        self.done = np.zeros(self.num_envs, bool)

    def frame(self, e):
        f = np.zeros(FRAME_SHAPE, np.uint8)
        f[0, 0], f[0, 1], f[0, 2] = self.t % 256, self.t // 256, e
        f[1] = self.rng.integers(0, 256, FRAME_SHAPE[1])  # content that only the frame carries
        return f

    def _fresh(self, e):
        return np.repeat(self.frame(e)[..., None], self.stack, axis=-1)

    def step(self, actions):
        """Returns (reward, terminated) of the step; resets the envs that were done instead."""
        self.t += 1
        reward = np.zeros(self.num_envs, np.float32)
        terminated = np.zeros(self.num_envs, bool)
        truncated = np.zeros(self.num_envs, bool)
        for e in range(self.num_envs):
            if self.done[e]:
                self.obs[e] = self._fresh(e)
                self.step_count[e] = 0
                continue
            self.obs[e] = np.concatenate([self.obs[e][..., 1:], self.frame(e)[..., None]], axis=-1)
            self.step_count[e] += 1
            reward[e] = 100 * self.t + 10 * e + actions[e]
            end = self.rng.random()
            terminated[e] = end < 0.15
            truncated[e] = not terminated[e] and (end > 0.9 or self.step_count[e] >= 7)
        self.done = terminated | truncated
        return reward, terminated


def decode(stack_newest):
    """(time, env) of a frame."""
    return int(stack_newest[0, 0]) + 256 * int(stack_newest[0, 1]), int(stack_newest[0, 2])


@pytest.fixture(scope="module")
def replay():
    return FrameReplay(capacity=NUM_ENVS * STEPS_PER_ENV, num_envs=NUM_ENVS, frame_shape=FRAME_SHAPE, frame_stack=STACK)


@pytest.fixture(scope="module")
def jitted(replay):
    return jax.jit(replay.add), jax.jit(replay.sample, static_argnums=2)


def test_bytes_per_transition_is_what_the_buffer_stores():
    replay = FrameReplay(capacity=256, num_envs=4, frame_shape=(64, 64), frame_stack=4)
    items = replay.init().items
    stored = sum(leaf.nbytes for leaf in jax.tree.leaves(items))
    assert replay.bytes_per_transition() == stored // replay.capacity
    # frame, then step_count, action, reward (4 B each) and terminated, is_reset (1 B each)
    assert replay.bytes_per_transition() == 64 * 64 + 3 * 4 + 2 * 1
    with_aux = FrameReplay(capacity=256, num_envs=4, frame_shape=(64, 64), frame_stack=4, aux_size=8)
    assert with_aux.bytes_per_transition() == 64 * 64 + 3 * 4 + 2 * 1 + 8 * 4
    stored = sum(leaf.nbytes for leaf in jax.tree.leaves(with_aux.init().items))
    assert with_aux.bytes_per_transition() == stored // with_aux.capacity
    assert items.frame.dtype == jnp.uint8


def _drive(replay, jitted, num_steps, seed):
    """Steps the fake envs and the replay together; returns the replay and the history."""
    add, _ = jitted
    rng = np.random.default_rng(seed)
    envs = FakeEnvs(NUM_ENVS, STACK, rng)
    state = replay.init()
    history = []  # history[t] = (obs, done) at time t, plus the transition from it
    for _ in range(num_steps):
        obs, step_count, done = envs.obs.copy(), envs.step_count.copy(), envs.done.copy()
        actions = rng.integers(0, 27, NUM_ENVS).astype(np.int32)
        reward, terminated = envs.step(actions)
        item = Item(  # what Trainer._rollout_step stores
            frame=jnp.asarray(obs[..., -1]),
            step_count=jnp.asarray(step_count),
            action=jnp.asarray(actions),
            reward=jnp.asarray(reward),
            terminated=jnp.asarray(terminated),
            is_reset=jnp.asarray(done),
            # auxiliary targets, when the replay keeps them: (time, env) of s
            aux=jnp.asarray(
                np.tile([[envs.t - 1.0, 0.0]], (NUM_ENVS, 1)) + np.eye(2)[1] * np.arange(NUM_ENVS)[:, None]
            )[:, : replay.aux_size],
        )
        state = add(state, item)
        history.append(dict(obs=obs, done=done, action=actions, reward=reward, terminated=terminated, item=item))
    history.append(dict(obs=envs.obs.copy()))
    return state, history


@pytest.mark.parametrize("num_steps", [3, STACK + 1, STEPS_PER_ENV, STEPS_PER_ENV + 5, 4 * STEPS_PER_ENV + 7])
def test_sampled_stacks_are_the_env_observations(replay, jitted, num_steps):
    _, sample = jitted
    state, history = _drive(replay, jitted, num_steps, seed=num_steps)
    count = min(num_steps, STEPS_PER_ENV)
    assert int(state.count) == count
    assert int(state.write_index) == num_steps % STEPS_PER_ENV
    expected_transitions = max(count - replay.window + 1, 0) * NUM_ENVS
    assert int(replay.num_transitions(state)) == expected_transitions
    assert state.items.frame.dtype == jnp.uint8

    batch = jax.device_get(sample(state, jax.random.PRNGKey(num_steps), 600))
    assert batch.obs.dtype == np.uint8 and batch.next_obs.dtype == np.uint8
    assert batch.obs.shape == (600, *FRAME_SHAPE, STACK) and batch.next_obs.shape == batch.obs.shape
    if expected_transitions == 0:
        assert not batch.valid.any()  # nothing is sampleable before a whole window is stored
        return

    # Transitions whose whole window (s's stack and the frame of s') is stored and not overwritten.
    oldest = num_steps - count
    allowed = {(t, e) for t in range(oldest + STACK - 1, num_steps - 1) for e in range(NUM_ENVS)}
    assert len(allowed) == expected_transitions
    seen = set()
    for i in range(len(batch.valid)):
        t, e = decode(batch.obs[i, ..., -1])
        assert (t, e) in allowed, f"sample {i} is transition {(t, e)}, outside the stored windows"
        seen.add((t, e))
        step = history[t]
        np.testing.assert_array_equal(batch.obs[i], step["obs"][e])
        np.testing.assert_array_equal(batch.next_obs[i], history[t + 1]["obs"][e])
        assert batch.action[i] == step["action"][e]
        assert batch.reward[i] == step["reward"][e]
        assert batch.terminated[i] == step["terminated"][e]
        assert batch.valid[i] == (not step["done"][e])  # a reset step is no transition
    assert seen == allowed  # uniform over 600 draws: every stored transition comes up


def test_fake_envs_cover_the_cases():
    """The history above has resets, short episodes (repeated first frames) and terminations."""
    _, history = _drive(
        FrameReplay(capacity=NUM_ENVS * STEPS_PER_ENV, num_envs=NUM_ENVS, frame_shape=FRAME_SHAPE, frame_stack=STACK),
        (lambda state, item: state, None),
        4 * STEPS_PER_ENV + 7,
        seed=4 * STEPS_PER_ENV + 7,
    )
    done = np.array([h["done"] for h in history[:-1]])
    terminated = np.array([h["terminated"] for h in history[:-1]])
    step_count = np.array([np.asarray(h["item"].step_count) for h in history[:-1]])
    assert done.sum() >= 5 and terminated.sum() >= 2
    assert (done & (step_count < STACK - 1)).any()  # an episode ends before its stack fills
    first_frames_repeated = [
        np.array_equal(h["obs"][e][..., 0], h["obs"][e][..., 1]) for h in history[:-1] for e in range(NUM_ENVS)
    ]
    assert any(first_frames_repeated) and not all(first_frames_repeated)


def test_first_window_is_invalid_until_stored(replay, jitted):
    """Before a whole window is stored, sampled transitions are marked invalid."""
    _, sample = jitted
    for num_steps in range(1, replay.window):
        state, _ = _drive(replay, jitted, num_steps, seed=100 + num_steps)
        assert int(replay.num_transitions(state)) == 0
        assert not sample(state, jax.random.PRNGKey(0), 32).valid.any()


def reference_n_step(history, t, e, n, gamma):
    """The n-step target of transition (t, e), by a plain loop over the stand-in's history:
    (reward sum, steps, terminated, next observation)."""
    total = 0.0
    for k in range(n):
        step = history[t + k]
        total += gamma**k * float(step["reward"][e])
        if step["terminated"][e]:
            return total, k + 1, True, history[t + k + 1]["obs"][e]
        if history[t + k + 1]["done"][e]:  # truncated: bootstrap from the episode's last state
            return total, k + 1, False, history[t + k + 1]["obs"][e]
    return total, n, False, history[t + n]["obs"][e]


@pytest.mark.parametrize("n_step", [2, 3, 5])
def test_n_step_targets_stop_at_terminations_and_bootstrap_through_truncations(n_step):
    gamma = 0.9
    replay = FrameReplay(
        capacity=NUM_ENVS * STEPS_PER_ENV,
        num_envs=NUM_ENVS,
        frame_shape=FRAME_SHAPE,
        frame_stack=STACK,
        n_step=n_step,
        gamma=gamma,
    )
    num_steps = 4 * STEPS_PER_ENV + 7
    state, history = _drive(replay, (jax.jit(replay.add), None), num_steps, seed=7 + n_step)
    batch = jax.device_get(jax.jit(replay.sample, static_argnums=2)(state, jax.random.PRNGKey(n_step), 800))
    oldest = num_steps - STEPS_PER_ENV
    allowed = {(t, e) for t in range(oldest + STACK - 1, num_steps - n_step) for e in range(NUM_ENVS)}
    assert int(replay.num_transitions(state)) == len(allowed)
    seen, cut_short, terminations = set(), 0, 0
    for i in np.flatnonzero(batch.valid):
        t, e = decode(batch.obs[i, ..., -1])
        assert (t, e) in allowed
        seen.add((t, e))
        total, steps, terminated, next_obs = reference_n_step(history, t, e, n_step, gamma)
        np.testing.assert_allclose(batch.reward[i], total, rtol=1e-6)
        assert bool(batch.terminated[i]) == terminated
        np.testing.assert_allclose(batch.discount[i], 0.0 if terminated else gamma**steps, rtol=1e-6)
        np.testing.assert_array_equal(batch.next_obs[i], next_obs)
        np.testing.assert_array_equal(batch.obs[i], history[t]["obs"][e])
        cut_short += steps < n_step
        terminations += terminated
    assert seen == {(t, e) for (t, e) in allowed if not history[t]["done"][e]}
    assert cut_short > 0 and terminations > 0  # the history exercises both ends


def test_one_step_samples_carry_the_one_step_discount(replay, jitted):
    _, sample = jitted
    state, _ = _drive(replay, jitted, 3 * STEPS_PER_ENV, seed=11)
    batch = jax.device_get(sample(state, jax.random.PRNGKey(1), 200))
    expected = np.where(batch.terminated, 0.0, replay.gamma)
    np.testing.assert_allclose(batch.discount, expected, rtol=1e-6)


def test_auxiliary_targets_are_those_of_the_sampled_observation():
    replay = FrameReplay(
        capacity=NUM_ENVS * STEPS_PER_ENV, num_envs=NUM_ENVS, frame_shape=FRAME_SHAPE, frame_stack=STACK, aux_size=2
    )
    state, _ = _drive(replay, (jax.jit(replay.add), None), 3 * STEPS_PER_ENV, seed=3)
    batch = jax.device_get(jax.jit(replay.sample, static_argnums=2)(state, jax.random.PRNGKey(2), 200))
    assert batch.aux.shape == (200, 2) and batch.aux.dtype == np.float32
    for i in range(200):
        assert tuple(batch.aux[i]) == decode(batch.obs[i, ..., -1])  # (time, env) of s
