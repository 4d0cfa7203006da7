"""The auxiliary targets (what the frames show, as numbers) and the network's auxiliary head."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_peg import scene
from train.auxiliary import AUX_SIZE, auxiliary_targets
from train.config import NetworkConfig
from train.networks import AUX_HEAD, QNetwork, without_aux_head


@pytest.mark.parametrize("stepped", [False, True], ids=["reset", "stepped"])
def test_targets_by_hand_for_batched_and_single_states(env, jit_batch_reset_step, stepped):
    """From the measures that the reset and the step keep in the state, against the poses."""
    states = jit_batch_reset_step(jax.random.key(3), jnp.asarray([0, 4, 13, 22, 26], jnp.int32))[int(stepped)]
    targets = np.asarray(jax.jit(auxiliary_targets)(states))
    assert targets.shape == (5, AUX_SIZE) and targets.dtype == np.float32
    ring = env.task.geometry.ring_qpos
    for k in range(5):
        qpos = np.asarray(states.data.qpos[k])
        w, z = qpos[ring + 3], qpos[ring + 6]
        yaw = 2 * math.atan2(z, w)
        x, y, roll = np.asarray(states.setpoint[k])
        expected = [
            (x - qpos[ring]) / 0.03,
            (y - qpos[ring + 1]) / 0.03,
            math.cos(2 * roll),
            math.sin(2 * roll),
            math.cos(3 * yaw),
            math.sin(3 * yaw),
            float(states.distance_mm[k]) / 30.0,
            float(states.angle_error_deg[k]) / 90.0,
        ]
        # The grasp point: the wall midpoint (read from the MJCF) closest to the tip.
        m = env.mj_model
        walls = [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(scene.RING_BODY).id]
        rotation = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        midpoints = qpos[ring : ring + 2] + m.geom_pos[walls, :2] @ rotation.T
        # The tip as the poses have it (a servo's lags its setpoint by a fraction of a mm).
        tip = np.asarray(states.data.site_xpos[k, m.site(scene.TIP_SITE).id])[:2]
        side = int(np.argmin(np.linalg.norm(midpoints - tip, axis=-1)))
        wall_quat = np.asarray(m.geom_quat[walls[side]], np.float64)
        normal_yaw = yaw + 2 * math.atan2(wall_quat[3], wall_quat[0])  # the walls turn about z only
        jaws = np.asarray(states.data.site_xmat[k, m.site(scene.TIP_SITE).id]).reshape(3, 3)[:2, 0]
        signed = math.atan2(jaws[1], jaws[0]) - normal_yaw
        expected += [*(tip - midpoints[side]) / 0.03, math.cos(2 * signed), math.sin(2 * signed)]
        angle_error = math.degrees(abs(math.remainder(signed, math.pi)))
        assert angle_error == pytest.approx(float(states.angle_error_deg[k]), abs=1e-2)
        np.testing.assert_allclose(targets[k], expected, rtol=1e-4, atol=1e-4)
    one = jax.tree.map(lambda x: x[2], states)
    np.testing.assert_allclose(np.asarray(auxiliary_targets(one)), targets[2], rtol=1e-6, atol=1e-6)


def test_shifting_the_whole_scene_leaves_the_offset_targets_alone(env, jit_reset, jit_forward):
    state = jit_reset(jax.random.key(4))
    ring, tool = env.task.geometry.ring_qpos, env.task.geometry.tool_qpos
    shift = jnp.array([0.004, -0.003])
    qpos = state.data.qpos.at[ring : ring + 2].add(shift).at[tool[:2]].add(shift)
    data = jit_forward(state.data.replace(qpos=qpos))
    moved = state.replace(data=data, setpoint=state.setpoint.at[:2].add(shift), **env.state_measures(data))
    assert not np.allclose(moved.ring_pose, state.ring_pose)
    np.testing.assert_allclose(np.asarray(auxiliary_targets(moved)), np.asarray(auxiliary_targets(state)), atol=1e-4)


def test_the_auxiliary_head_is_dropped_for_acting():
    config = NetworkConfig(conv_features=(8, 8), conv_kernels=(4, 3), conv_strides=(2, 2), hidden=16)
    frames = jnp.zeros((2, 32, 32, 4), jnp.uint8)
    network = QNetwork(config, 27, aux_outputs=AUX_SIZE)
    params = network.init(jax.random.PRNGKey(0), frames, with_aux=True)
    q, aux = network.apply(params, frames, with_aux=True)
    assert q.shape == (2, 27) and aux.shape == (2, AUX_SIZE)
    acting = without_aux_head(params)
    assert AUX_HEAD in params["params"] and AUX_HEAD not in acting["params"]
    plain = QNetwork(config, 27)  # what a loaded policy builds
    np.testing.assert_array_equal(plain.apply(acting, frames), q)
    assert jax.tree.structure(plain.init(jax.random.PRNGKey(0), frames)) == jax.tree.structure(acting)
