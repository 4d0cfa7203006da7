"""The Gymnasium env: registration, Gymnasium's env checker, semantics, a short SB3 run, and the
benchmark's mapping of our trainer's settings onto SB3's DQN, its conversion of SB3's Q-network
to ours, and its marks.

Every env here has 64x64 frames (the default task's, or the `cpu` preset's in the benchmark's
tests); no MJX step is compiled.
"""

import dataclasses
import warnings

import jax
import numpy as np
import pytest

from mjx_peg import EnvConfig
from mjx_peg.mujoco_env import MujocoPegTransferEnv

gymnasium = pytest.importorskip("gymnasium")  # the `gym` extra
torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import mjx_peg.gym_env  # noqa: E402


@pytest.fixture(scope="module")
def one_torch_thread():
    """SB3 on one thread: on a busy 2-core machine, two OpenMP threads run many times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_registered_and_made_by_id():
    assert mjx_peg.gym_env.ENV_ID in gymnasium.registry
    mjx_peg.gym_env.register()  # idempotent
    env = gymnasium.make("MjxPeg-v0")
    assert isinstance(env.unwrapped, mjx_peg.gym_env.PegTransferGymEnv)
    assert env.observation_space == gymnasium.spaces.Box(0, 255, (64, 64, 4), np.uint8)
    assert env.action_space == gymnasium.spaces.Discrete(27)
    assert env.unwrapped.metadata["render_fps"] == 50  # 10 substeps of 2 ms per action
    # The module:id form imports the module itself.
    other = gymnasium.make("mjx_peg.gym_env:MjxPeg-v0", config=EnvConfig(max_steps=7), contacts=True)
    assert other.unwrapped.config.max_steps == 7 and other.unwrapped.env.contacts


def test_check_env_passes():
    env = gymnasium.make("MjxPeg-v0", render_mode="rgb_array").unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert not [str(w.message) for w in caught]
    frame = env.render()
    assert frame.shape == (144, 192, 3) and frame.dtype == np.uint8 and frame.std() > 0


def test_gymnasium_semantics():
    env = gymnasium.make("MjxPeg-v0", config=EnvConfig(max_steps=2))
    obs, info = env.reset(seed=3)
    twin = MujocoPegTransferEnv(EnvConfig())
    twin_obs, twin_info = twin.reset(seed=3)
    np.testing.assert_array_equal(obs, twin_obs)  # the same start as the MJX env's key(3)
    assert info == twin_info
    _, reward, terminated, truncated, info = env.step(13)
    assert isinstance(reward, float) and not terminated and not truncated
    _, _, terminated, truncated, info = env.step(np.int64(13))
    assert truncated and not terminated and info["is_success"] is False
    # No auto-reset inside: a finished episode must be reset.
    with pytest.raises(RuntimeError, match="reset"):
        env.step(13)
    start = twin.sample_start(5)
    obs, info = env.reset(options={"start": start})
    assert info["position"] == start.position and info["step_count"] == 0
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"begin": start})
    with pytest.raises(ValueError, match="action"):
        env.step(27)
    with pytest.raises(ValueError, match="render_mode"):
        mjx_peg.gym_env.PegTransferGymEnv(render_mode="human")


def test_unseeded_resets_draw_their_seed_from_np_random():
    a, b = mjx_peg.gym_env.PegTransferGymEnv(), mjx_peg.gym_env.PegTransferGymEnv()
    a.np_random, _ = gymnasium.utils.seeding.np_random(1)
    b.np_random, _ = gymnasium.utils.seeding.np_random(1)
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])  # ... and then follow one sequence


def test_a_short_sb3_run(one_torch_thread):
    from stable_baselines3 import DQN
    from stable_baselines3.common.vec_env import VecTransposeImage

    model = DQN(
        "CnnPolicy",
        gymnasium.make("MjxPeg-v0", config=EnvConfig(max_steps=20)),
        buffer_size=200,
        learning_starts=64,
        batch_size=8,
        train_freq=8,
        target_update_interval=50,
        seed=0,
        device="cpu",
    )
    assert isinstance(model.get_env(), VecTransposeImage)  # channels last, transposed by SB3
    model.learn(total_timesteps=160)
    assert model.num_timesteps == 160 and model._n_updates > 0
    action, _ = model.predict(np.zeros((64, 64, 4), np.uint8), deterministic=True)
    assert 0 <= int(action) < 27


# ----------------------------------------------------------------------------------------
# The benchmark's settings (benchmarks.gym_peer)
# ----------------------------------------------------------------------------------------
def test_benchmark_maps_our_settings_onto_sb3(one_torch_thread):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from benchmarks import gym_peer
    from train.losses import learning_rewards
    from train.networks import QNetwork

    config = gym_peer.GymBenchArgs().train_config()  # the cpu preset: the README's main command
    small = dataclasses.replace(config, num_envs=2, batch_size=4)
    vec_env = DummyVecEnv([lambda: gym_peer.make_training_env(small)] * 2)
    model = gym_peer.sb3_dqn(small, vec_env, seed=0)
    assert model.gamma == config.gamma and model.n_steps == config.n_step == 3 and model.batch_size == 4
    assert model.learning_starts == config.learning_starts and model.buffer_size == config.buffer_size
    assert model.train_freq.frequency == config.rollout_steps
    assert model.gradient_steps == round(config.replay_ratio * 2 * config.rollout_steps)
    assert model.max_grad_norm == config.max_grad_norm
    # The preset's Polyak target: SB3 steps its target after every vec-env step, by as many of
    # our steps as the gradient steps that vec-env step holds.
    assert config.target_update == "polyak"
    assert (model.tau, model.target_update_interval) == gym_peer.sb3_target_update(small)
    tau, interval = gym_peer.sb3_target_update(config)
    assert interval == config.num_envs
    per_epoch = config.updates_per_epoch  # gradient steps over rollout_steps vec-env steps
    assert (1 - tau) ** config.rollout_steps == pytest.approx((1 - config.polyak_tau) ** per_epoch, rel=1e-9)
    # A hard copy every target_period gradient steps: one every target_period / replay_ratio env steps.
    hard = dataclasses.replace(config, target_update="hard", target_period=250)
    assert gym_peer.sb3_target_update(hard) == (1.0, round(250 / config.replay_ratio))
    assert model.exploration_schedule(1.0) == 1.0
    remaining = 1.0 - config.epsilon_decay_steps / config.total_env_steps
    assert model.exploration_schedule(remaining) == pytest.approx(config.epsilon_end)
    # Adam's step size falls linearly from the preset's start to its end, as ours does.
    assert model.lr_schedule(1.0) == pytest.approx(config.learning_rate)
    assert model.lr_schedule(0.0) == pytest.approx(config.learning_rate_end)
    assert model.policy.optimizer.defaults["eps"] == 1e-8
    # The same torso and sizes as our Q-network without the dueling head.
    network = gym_peer.sb3_network_config(config)
    assert not network.dueling and network.conv_features == config.network.conv_features
    theirs = sum(p.numel() for p in model.q_net.parameters())
    params = QNetwork(network, 27).init(jax.random.PRNGKey(0), np.zeros((1, 64, 64, 4), np.uint8))
    assert theirs == sum(x.size for x in jax.tree.leaves(params))
    # The rewards SB3 learns from are the trainer's, computed from the same step.
    obs = vec_env.reset()
    before = [dict(env._last) for env in vec_env.envs]
    _, rewards, _, infos = vec_env.step(np.array([0, 26]))
    for reward, info, last in zip(rewards, infos, before, strict=True):
        expected = learning_rewards(
            config,
            np.float64(info["eq1_reward"]),
            np.bool_(False),
            np.float64(last["distance_mm"] - info["distance_mm"]),
            np.float64(last["angle_error_deg"] - info["angle_error_deg"]),
            np.bool_(info["is_success"]),
        )
        assert reward == pytest.approx(float(expected), abs=1e-5)
    gain = before[0]["distance_mm"] - infos[0]["distance_mm"]
    gain += config.angle_weight * (before[0]["angle_error_deg"] - infos[0]["angle_error_deg"])
    assert rewards[0] == pytest.approx(gain * config.reward_scale, abs=1e-5)  # not the goal: no bonus
    assert obs.shape == (2, 64, 64, 4)


def test_sb3_q_network_converts_to_ours(one_torch_thread):
    """The converted parameters give our QNetwork SB3's action values, frame for frame."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from benchmarks import gym_peer
    from train.networks import QNetwork

    config = dataclasses.replace(gym_peer.GymBenchArgs().train_config(), num_envs=1, batch_size=4)
    model = gym_peer.sb3_dqn(config, DummyVecEnv([lambda: gym_peer.make_training_env(config)]), seed=3)
    frames = np.random.default_rng(0).integers(0, 256, (5, 64, 64, 4), dtype=np.uint8)
    with torch.no_grad():  # SB3's q_net scales the channel-first frames by 1/255 itself
        theirs = model.q_net(torch.as_tensor(frames.transpose(0, 3, 1, 2))).numpy()
    ours = QNetwork(gym_peer.sb3_network_config(config), 27).apply(gym_peer.sb3_params_to_flax(model.q_net), frames)
    np.testing.assert_allclose(np.asarray(ours), theirs, rtol=1e-4, atol=1e-5)
    assert np.ptp(theirs) > 0  # not a constant network
    assert not np.array_equal(np.argmax(theirs, -1), np.zeros(5))  # nor a constant action


def test_marks_take_the_policy_each_learner_had_then():
    from benchmarks.gym_peer import MarkClock

    now = [0.0]
    clock = MarkClock(budget_seconds=100.0, mark_every=30.0, now=lambda: now[0])
    clock.check(0, "init")
    now[0] = 40.0  # the first update ends after the mark of 30 s: 30 s had the initial policy
    clock.check(10, "a")
    now[0] = 95.0  # 60 s and 90 s passed during the second update
    clock.check(20, "b")
    assert [(s.seconds, s.env_steps, s.params) for s in clock.snapshots] == [
        (30, 0, "init"),
        (60, 10, "a"),
        (90, 10, "a"),
    ]
    now[0] = 130.0  # an update that ends past the budget comes too late
    clock.check(30, "c")
    assert clock.over_budget()
    clock.finish()
    assert [(s.seconds, s.env_steps, s.params) for s in clock.snapshots[3:]] == [(100.0, 20, "b")]
    # A learner done early keeps its last policy for the marks left; the end is when it stopped.
    now[0] = 0.0
    early = MarkClock(budget_seconds=100.0, mark_every=30.0, now=lambda: now[0])
    early.check(0, "init")
    now[0] = 50.0
    early.check(10, "a")
    early.finish()
    assert [(s.seconds, s.params) for s in early.snapshots] == [(30, "init"), (60, "a"), (90, "a"), (50.0, "a")]


def test_benchmark_compares_at_equal_marks():
    from benchmarks.gym_peer import compare

    def curve(*rates):
        return [{"seconds": 60.0 * (i + 1), "success_rate": r} for i, r in enumerate(rates)]

    assert compare({"ours": curve(0.5, 0.9, 0.9), "sb3": curve(0.2, 0.3, 0.3)}) == {
        "marks": 2,
        "ours_ahead": 2,
        "at_every_mark": True,
    }
    assert compare({"ours": curve(0.1, 0.9, 0.9), "sb3": curve(0.2, 0.3, 0.3)})["ours_ahead"] == 1
    assert compare({"ours": curve(0.1, 0.9, 0.9), "sb3": curve(0.2, 0.3, 0.3)})["at_every_mark"] is False
    assert compare({"ours": curve(0.5)}) == {}


def test_benchmark_arguments_are_checked():
    from benchmarks.gym_peer import GymBenchArgs

    for field, value in (
        ("preset", "laptop"),
        ("budget_seconds", 0.0),
        ("mark_every", 700.0),
        ("eval_episodes", 0),
        ("env_steps", 0),
        ("learners", ("x",)),
    ):
        with pytest.raises(ValueError, match=field):
            GymBenchArgs(**{field: value})
