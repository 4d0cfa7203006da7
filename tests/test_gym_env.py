"""The Gymnasium env: registration, Gymnasium's env checker, semantics, a short SB3 run, and the
benchmark's mapping of our trainer's settings onto SB3's DQN.

Every env here has the default task's static config (64x64 frames) except the benchmark's
(32x32), so the C runtime's helpers compile twice at most; no MJX step is compiled.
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
    from train.networks import QNetwork

    config = gym_peer.bench_config(6144)
    assert config.env == gym_peer.BENCH_ENV
    vec_env = DummyVecEnv([lambda: gym_peer.make_training_env(config)] * 2)
    model = gym_peer.sb3_dqn(dataclasses.replace(config, num_envs=2, batch_size=4), vec_env, seed=0)
    assert model.gamma == 0.8 and model.batch_size == 4 and model.learning_starts == 1024
    assert model.train_freq.frequency == 16 and model.gradient_steps == round(0.25 * 2 * 16)
    assert model.target_update_interval == 800 and model.tau == 1.0 and model.max_grad_norm == 10.0
    assert model.exploration_schedule(1.0) == 1.0
    assert model.exploration_schedule(1.0 - 6000 / 6144) == pytest.approx(0.05)
    assert model.policy.optimizer.defaults["eps"] == 1e-8 and model.policy.optimizer.defaults["lr"] == 5e-4
    # The same layers and sizes as our Q-network.
    theirs = sum(p.numel() for p in model.q_net.parameters())
    params = QNetwork(config.network, 27).init(jax.random.PRNGKey(0), np.zeros((1, 32, 32, 4), np.uint8))
    assert theirs == sum(x.size for x in jax.tree.leaves(params))
    # The rewards the learner sees: Eq. 1, masked across a wall change, clipped, scaled.
    vec_env.reset()
    _, rewards, _, infos = vec_env.step(np.array([0, 26]))
    for reward, info in zip(rewards, infos, strict=True):
        assert reward == pytest.approx(np.clip(info["eq1_reward"], -100, 100) * 0.01, abs=1e-6)
    assert gym_peer.paper_learning_reward(config, 8100.0, wall_switch=False) == pytest.approx(1.0)
    assert gym_peer.paper_learning_reward(config, 8100.0, wall_switch=True) == 0.0
    with pytest.raises(ValueError, match="reward_transform"):
        gym_peer.paper_learning_reward(dataclasses.replace(config, reward_transform="signed_sqrt"), 1.0, False)


def test_benchmark_arguments_are_checked():
    from benchmarks.gym_peer import GymBenchArgs

    for field, value in (("env_steps", 100), ("eval_every", 0), ("target_success", 1.5), ("learners", ("x",))):
        with pytest.raises(ValueError, match=field):
            GymBenchArgs(**{field: value})
