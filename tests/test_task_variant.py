"""A task variant made by its config alone: the FLS board with four positions on other pegs,
targets drawn from two of them. The MJX env, the MuJoCo (C) env and the interactive runtime
all run it without a line of code changed (they share `mjx_peg.task.PegTask`)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mjx_peg import EnvConfig, make_env
from mjx_peg import scene as scene_lib
from mjx_peg.dimensions import LAYOUTS
from mjx_peg.geometry import SceneGeometry
from mjx_peg.mujoco_env import MujocoPegTransferEnv
from teleop.config import AutonomyConfig, SessionConfig, TrialConfig
from teleop.operators.scripted import ScriptedOperator
from teleop.runtime import Session, SimulatedClock

PEGS = (3, 5, 8, 11)
"""Indices into the FLS layout's twelve pegs: positions 1 to 4 of the variant."""
VARIANT = EnvConfig(layout="fls", position_pegs=PEGS, start_positions=(2, 4))
FLS_PEGS_MM = np.array(LAYOUTS["fls"]().pegs)


@pytest.fixture(scope="module")
def variant_env():
    return make_env(VARIANT)


def test_the_config_checks_the_pegs_and_the_start_positions():
    assert VARIANT.num_positions == 4 and EnvConfig().num_positions == 3
    with pytest.raises(ValueError, match=r"^position_pegs: \(3, 12\): the 'fls' layout's pegs are 0 to 11"):
        EnvConfig(layout="fls", position_pegs=(3, 12))
    with pytest.raises(ValueError, match=r"^position_pegs: repeats a peg"):
        EnvConfig(layout="fls", position_pegs=(3, 3))
    with pytest.raises(ValueError, match=r"^start_positions: \(5,\): positions are 1 to 4"):
        EnvConfig(layout="fls", position_pegs=PEGS, start_positions=(5,))
    with pytest.raises(ValueError, match=r"^start_positions: \(4,\): positions are 1, 2 or 3"):
        EnvConfig(layout="fls", start_positions=(4,))


def test_the_mjx_env_starts_the_target_on_the_variants_pegs_and_sees_it(variant_env):
    env = variant_env
    np.testing.assert_allclose(env.task.positions_xy * 1e3, FLS_PEGS_MM[list(PEGS)], atol=1e-4)  # the file has 0.1 um
    reset = jax.jit(env.batch_reset, static_argnums=1)
    states = reset(jax.random.key(0), 8)
    positions = np.asarray(states.position)
    assert set(positions.tolist()) == {2, 4}  # both start positions drawn, only those
    ring_xy, _ = env.ring_pose(states.data)
    np.testing.assert_allclose(np.asarray(ring_xy) * 1e3, FLS_PEGS_MM[np.array(PEGS)[positions - 1]], atol=1e-3)
    # The observation renderer's windows were fitted over the variant's positions: its frames
    # are the full renderer's, pixel for pixel.
    frame = jax.jit(jax.vmap(env.render))(states.data)
    full = jax.jit(jax.vmap(lambda data: env.renderer.frame(data.geom_xpos, data.geom_xmat)))(states.data)
    np.testing.assert_array_equal(np.asarray(frame), np.asarray(full))
    stepped = jax.jit(env.batch_step)(states, np.full(8, 13, np.int32))
    assert np.all(np.asarray(stepped.step_count) == 1)


def test_the_mujoco_env_starts_where_the_mjx_env_does(variant_env):
    cenv = MujocoPegTransferEnv(VARIANT)
    obs, info = cenv.reset(seed=3)
    state = variant_env.reset(jax.random.key(3))
    assert info["position"] == int(state.position)
    np.testing.assert_allclose(cenv.data.qpos, np.asarray(state.data.qpos), atol=1e-6)
    np.testing.assert_array_equal(obs, np.asarray(state.obs))


def test_the_runtime_transfers_the_ring_between_the_variants_positions():
    config = SessionConfig(env=VARIANT, autonomy=AutonomyConfig(start_mode="manual", allow_auto=False))
    clock = SimulatedClock()
    geometry = SceneGeometry.from_model(scene_lib.load_scene(scene_lib.asset_path("fls")))
    operator = ScriptedOperator(geometry, config.mapping, clock=clock)
    session = Session(operator, None, config, clock=clock, observers=[operator.observe])
    np.testing.assert_allclose(session.peg_mm(4), FLS_PEGS_MM[PEGS[3]], atol=1e-4)
    with pytest.raises(ValueError, match=r"^target_position: the task has positions 1 to 4, not 5"):
        session.stage_trial(TrialConfig(source_position=1, target_position=5))
    result, _ = session.run_trial(TrialConfig(source_position=4, target_position=1, ring_yaw_deg=10.0))
    assert result.success, result
    ring_xy = session.data.xpos[session.geometry.ring_body][:2] * 1e3
    assert np.linalg.norm(ring_xy - FLS_PEGS_MM[PEGS[0]]) < 3.0
    session.close()
