"""The MDP on MuJoCo (C): parity with the MJX env, contacts, episodes, evaluation, bad input.

Uses the session's compiled MJX functions (tests/conftest.py: the default env's `reset` and
`_step`). Every C env here has a
config that differs from the default only in episode fields, so they share one compile of the
C runtime's helpers (renderer and grasp metrics).
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_peg import EnvConfig, RenderConfig, scene
from mjx_peg.mujoco_env import EpisodeResults, MujocoPegTransferEnv, Start, run_policy

_MM = 1e-3
QPOS_TOL_M = 1e-4
"""Largest difference in any joint position between MJX (float32) and MuJoCo (C, float64)."""
MIN_EQUAL_PIXELS = 0.99
"""Fraction of observation pixels that must be bit-identical (measured: all of them)."""


def act(index: int) -> jax.Array:
    return jnp.asarray(index, jnp.int32)


@pytest.fixture(scope="module")
def cenv():
    """The default config on C MuJoCo (contacts off, as in the config)."""
    return MujocoPegTransferEnv(EnvConfig())


def assert_same(state, obs, reward, terminated, truncated, info, cenv):
    """One MJX state against what the C env returned for the same step."""
    np.testing.assert_allclose(np.asarray(state.data.qpos), cenv.data.qpos, atol=QPOS_TOL_M)
    np.testing.assert_allclose(float(state.distance_mm), info["distance_mm"], atol=0.05)
    np.testing.assert_allclose(float(state.angle_error_deg), info["angle_error_deg"], atol=0.05)
    np.testing.assert_allclose(float(state.reward), reward, atol=0.05, rtol=1e-3)
    assert int(state.grasp_side) == info["grasp_side"]
    assert int(state.position) == info["position"]
    assert int(state.step_count) == info["step_count"]
    assert bool(state.terminated) == terminated and bool(state.truncated) == truncated
    mjx_obs = np.asarray(state.obs)
    assert obs.shape == mjx_obs.shape and obs.dtype == np.uint8
    assert np.mean(obs == mjx_obs) >= MIN_EQUAL_PIXELS


def run_both(mjx_step, state, cenv, actions):
    """Steps MJX (auto-reset) and C (explicit reset after an episode's end) with the same actions.

    Returns the number of episode ends seen as (terminations, truncations).
    """
    ends = [0, 0]
    for a in actions:
        state = mjx_step(state, act(a))
        if cenv.done:  # MJX's step after an episode's end resets and ignores the action
            obs, info = cenv.reset()
            reward, terminated, truncated = 0.0, False, False
        else:
            obs, reward, terminated, truncated, info = cenv.step(a)
        assert_same(state, obs, reward, terminated, truncated, info, cenv)
        ends[0] += terminated
        ends[1] += truncated
    return ends


# ----------------------------------------------------------------------------------------
# Parity with the MJX env
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reset_matches_mjx(cenv, jit_reset, seed):
    state = jit_reset(jax.random.key(seed))
    obs, info = cenv.reset(seed=seed)
    np.testing.assert_array_equal(obs, np.asarray(state.obs))
    assert_same(state, obs, 0.0, False, False, info, cenv)
    assert cenv.setpoint.dtype == np.float32
    np.testing.assert_array_equal(cenv.setpoint, np.asarray(state.setpoint))


def test_random_actions_match_mjx(cenv, jit_reset, jit_step):
    actions = np.random.default_rng(0).integers(0, 27, 30).tolist()
    state = jit_reset(jax.random.key(5))
    cenv.reset(seed=5)
    run_both(jit_step, state, cenv, actions)


def test_truncation_and_next_starts_match_mjx(cenv, jit_reset, jit_step):
    """A copied state 2 steps before the limit: both truncate, and `reset()` draws MJX's next start."""
    limit = cenv.config.max_steps
    state = jit_reset(jax.random.key(7))
    state = state.replace(step_count=jnp.asarray(limit - 2, jnp.int32))
    cenv.set_state_from(state)
    assert cenv.info["step_count"] == limit - 2
    ends = run_both(jit_step, state, cenv, [3, 23, 13, 5, 21])  # the 3rd action only resets
    assert ends == [0, 1]


def goal_state(cenv, state, side: int):
    """The MJX state with the tool at rest over a wall's midpoint, jaws across it.

    The pose comes from the C env's kinematics, and d, the angle and the frames from its reset
    to that start. The MJX data's derived fields (xpos, ...) stay stale: `step` recomputes them
    from qpos before it integrates, and reads nothing else of the state's data.
    """
    m = cenv.model
    cenv.set_state_from(state)
    walls = [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(scene.RING_BODY).id]
    tip = cenv.data.geom_xpos[walls[side], :2]
    normal = cenv.data.geom_xmat[walls[side]].reshape(3, 3)[:2, 0]
    roll = (math.atan2(normal[1], normal[0]) + math.pi / 2) % math.pi - math.pi / 2
    qpos = np.array(state.data.qpos, np.float64)
    for joint, value in (("tool_x", tip[0]), ("tool_y", tip[1]), ("roll", roll)):
        qpos[m.joint(joint).qposadr[0]] = value
    setpoint = np.array([tip[0], tip[1], roll], np.float32)
    obs, info = cenv.reset(start=Start(qpos, setpoint, int(state.position)))
    data = state.data.replace(
        qpos=jnp.asarray(qpos, state.data.qpos.dtype),
        qvel=jnp.zeros_like(state.data.qvel),
        ctrl=jnp.asarray(cenv.data.ctrl, state.data.ctrl.dtype),
    )
    return state.replace(
        data=data,
        obs=jnp.asarray(obs),
        setpoint=jnp.asarray(setpoint),
        distance_mm=jnp.float32(info["distance_mm"]),
        angle_error_deg=jnp.float32(info["angle_error_deg"]),
        grasp_side=jnp.int32(info["grasp_side"]),
    )


def test_termination_matches_mjx_from_a_copied_state(cenv, jit_reset, jit_step):
    before = goal_state(cenv, jit_reset(jax.random.key(11)), side=1)
    assert float(before.distance_mm) < 1.0 and float(before.angle_error_deg) < 1.0
    obs, _ = cenv.set_state_from(before)
    np.testing.assert_array_equal(obs, np.asarray(before.obs))
    np.testing.assert_allclose(cenv.data.qpos, np.asarray(before.data.qpos), atol=QPOS_TOL_M)
    # One no-op step: both terminate; then MJX auto-resets and C's reset() draws that start.
    ends = run_both(jit_step, before, cenv, [13, 4, 20])
    assert ends == [1, 0]
    with pytest.raises(ValueError, match="batch"):
        cenv.set_state_from(before.replace(step_count=jnp.zeros(2, jnp.int32)))


# ----------------------------------------------------------------------------------------
# Physics options
# ----------------------------------------------------------------------------------------
def test_contacts_follow_the_config_by_default(cenv):
    off = mujoco.mjtDisableBit
    assert not cenv.contacts
    assert cenv.model.opt.disableflags & int(off.mjDSBL_CONTACT)
    full = MujocoPegTransferEnv(EnvConfig(contacts=True))
    assert full.contacts and full.config.contacts and full.model.opt.disableflags == 0
    assert MujocoPegTransferEnv(EnvConfig(), contacts=True).model.opt.disableflags == 0


def test_a_policy_trained_on_the_kinematic_instrument_runs_on_the_servos_with_contacts():
    """MuJoCo (C) always runs the servos: a kinematic training config is played with contacts
    (as `train.sim_to_sim` and the runtime do), not refused."""
    full = MujocoPegTransferEnv(EnvConfig(instrument="kinematic"), contacts=True)
    assert full.contacts and full.config.instrument == "servo" and full.model.opt.disableflags == 0
    full.reset(seed=0)
    obs, reward, _, truncated, _ = full.step(26)
    assert obs.shape == (64, 64, 4) and np.isfinite(reward) and not truncated


def test_a_policy_trained_with_the_pallas_kernel_plays_with_contacts_on_the_same_frames():
    """The `gpu-fast` preset's policies draw their training frames with the Pallas kernel, which
    the env with contacts does not use: MuJoCo (C) plays them on the renderer's JAX ops (the
    same pixels) instead of refusing the config (as `train.sim_to_sim` did)."""
    trained = EnvConfig(instrument="kinematic", render=RenderConfig(kernel="pallas"))
    pallas = MujocoPegTransferEnv(trained, contacts=True)
    xla = MujocoPegTransferEnv(dataclasses.replace(trained, render=RenderConfig()), contacts=True)
    assert pallas.config.render.kernel == "xla" and pallas.config == xla.config
    for env in (pallas, xla):
        env.reset(seed=3)
    np.testing.assert_array_equal(pallas.step(26)[0], xla.step(26)[0])


def test_full_physics_keeps_the_ring_on_its_peg():
    env = MujocoPegTransferEnv(EnvConfig(), contacts=True)
    obs, info = env.reset(seed=3)
    ring = env.model.body(scene.RING_BODY).id
    start = env.data.xpos[ring].copy()
    for a in (13, 0, 26, 13, 13):
        obs, reward, _, _, info = env.step(a)
        assert math.isfinite(reward) and math.isfinite(info["distance_mm"])
    assert obs.shape == env.observation_shape
    # Under gravity, on the board: it settles without drifting off the peg.
    assert np.linalg.norm(env.data.xpos[ring] - start) < 0.5 * _MM


# ----------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------
def oracle(env: MujocoPegTransferEnv):
    """A policy (obs ignored) that reads the env: steps the tip towards the closest wall midpoint."""
    m = env.model
    walls = [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(scene.RING_BODY).id]

    def policy(_obs):
        tip = env.tip_position[:2] / _MM
        mids = env.data.geom_xpos[walls, :2] / _MM
        delta = mids[np.argmin(np.linalg.norm(mids - tip, axis=-1))] - tip
        ix = 1 + int(np.sign(delta[0])) if abs(delta[0]) > 3.0 else 1
        iy = 1 + int(np.sign(delta[1])) if abs(delta[1]) > 4.0 else 1
        return np.int64(9 * ix + 3 * iy + 1)

    return policy


def test_run_policy_scores_an_oracle_and_a_no_op():
    reach = MujocoPegTransferEnv(EnvConfig(success_angle_deg=90.0, max_steps=25))
    results = reach.run_policy(oracle(reach), episodes=3, seed=0)
    assert isinstance(results, EpisodeResults)
    assert results.success.all() and results.success_rate == 1.0
    assert (results.length < 25).all() and (results.final_distance_mm <= 10.0).all()
    assert (results.episode_return > 0).all()
    idle = run_policy(lambda obs: jnp.array([13]), episodes=2, seed=0, config=EnvConfig(max_steps=3))
    assert not idle.success.any() and idle.length.tolist() == [3, 3]
    assert set(idle.position.tolist()) <= {1, 2, 3}
    summary = idle.summary()
    assert summary["episodes"] == 2 and summary["success_rate"] == 0.0


# ----------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------
def test_bad_input_is_named(cenv):
    cenv.reset(seed=0)
    for bad, match in ((27, r"\[0, 27\)"), (-1, r"\[0, 27\)"), (1.0, "integer"), (np.array([1, 2]), "one index")):
        with pytest.raises(ValueError, match="action"):
            cenv.step(bad)
        with pytest.raises(ValueError, match=match):
            cenv.step(bad)
    with pytest.raises(ValueError, match="seed"):
        cenv.reset(seed="0")
    with pytest.raises(ValueError, match="config"):
        MujocoPegTransferEnv({"max_steps": 3})
    with pytest.raises(ValueError, match="contacts"):
        MujocoPegTransferEnv(EnvConfig(), contacts="yes")
    with pytest.raises(ValueError, match="episodes"):
        cenv.run_policy(lambda obs: 13, episodes=0)
    fresh = MujocoPegTransferEnv(EnvConfig(max_steps=1))
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(13)
    fresh.reset(seed=0)
    fresh.step(13)  # truncated
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(13)
