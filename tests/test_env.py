"""The MJX environment: smoke test, resets, steps, clamping, episode ends, auto-reset, batches.

Compiles, for the whole session (tests/conftest.py): the default env's `reset` and `_step`, an
MJX forward (to rebuild states edited through qpos), one batched reset-then-step, and the step
of one env truncated after 3 steps. Every call passes actions as `jnp.int32` and keys from
`jax.random.key`, so no call retraces; `test_no_retrace` checks that.
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_peg import NUM_ACTIONS, EnvConfig, make_env, paper_reward, scene
from mjx_peg.dimensions import scene_dimensions

_MM = 1e-3
DIMS = scene_dimensions("paper")
LAYOUT = DIMS.layout
SERVO_LAG_MM = 0.5
"""How far the tip may trail its setpoint one action (10 substeps, 20 ms) after a step."""


def act(index: int) -> jax.Array:
    """An action as the compiled step expects it (a strongly typed int32 scalar)."""
    return jnp.asarray(index, jnp.int32)


def tip_mm(env, state) -> np.ndarray:
    return np.asarray(env.physics(state).site_xpos[env.mj_model.site(scene.TIP_SITE).id]) / _MM


def qpos_index(env, joint: str) -> int:
    return int(env.mj_model.joint(joint).qposadr[0])


def ring_pose(env, state) -> tuple[np.ndarray, np.ndarray]:
    """The ring's centre (mm) and horizontal rotation (2, 2) in a state."""
    body = env.mj_model.body(scene.RING_BODY).id
    xpos = np.asarray(state.data.xpos[body], np.float64)
    xmat = np.asarray(state.data.xmat[body], np.float64).reshape(3, 3)
    return xpos[:2] / _MM, xmat[:2, :2]


def ring_yaw(env, state) -> float:
    _, rot = ring_pose(env, state)
    return math.atan2(rot[1, 0], rot[0, 0])


def walls_world(env, state) -> tuple[np.ndarray, np.ndarray]:
    """World wall midpoints (mm) and outward unit normals, read from the MJCF geoms."""
    m = env.mj_model
    ring = m.body(scene.RING_BODY).id
    walls = [g for g in range(m.ngeom) if m.geom_bodyid[g] == ring]
    local_mid = m.geom_pos[walls, :2] / _MM
    local_normal = []
    for g in walls:
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, m.geom_quat[g])
        local_normal.append(mat.reshape(3, 3)[:2, 0])
    centre, rot = ring_pose(env, state)
    return centre + local_mid @ rot.T, np.asarray(local_normal) @ rot.T


def predicted_errors(env, state, setpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d (mm) and the angle error (deg) the tool would have, at rest, at each setpoint (n, 3)."""
    mids, normals = walls_world(env, state)
    distances = np.linalg.norm(setpoints[:, None, :2] / _MM - mids[None], axis=-1)  # (n, sides)
    side = np.argmin(distances, axis=-1)
    normal_angle = np.arctan2(normals[side, 1], normals[side, 0])
    delta = np.mod(setpoints[:, 2] - normal_angle, np.pi)
    return distances.min(axis=-1), np.degrees(np.minimum(delta, np.pi - delta))


def setpoint_bounds(env) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, x1, y1 = LAYOUT.workspace
    roll_lo, roll_hi = env.mj_model.jnt_range[env.mj_model.joint("roll").id]
    return np.array([x0 * _MM, y0 * _MM, roll_lo]), np.array([x1 * _MM, y1 * _MM, roll_hi])


def action_steps(env) -> np.ndarray:
    """The action table in the setpoint's units (m, m, rad)."""
    return np.asarray(env.actions, np.float64) * np.array([_MM, _MM, math.pi / 180.0])


def place_tool(env, jit_forward, state, tip_xy_mm, roll):
    """The state with the tool at rest at a tip position and roll (setpoint and metrics to match)."""
    qpos = np.array(state.data.qpos)
    qpos[qpos_index(env, "tool_x")] = tip_xy_mm[0] * _MM
    qpos[qpos_index(env, "tool_y")] = tip_xy_mm[1] * _MM
    qpos[qpos_index(env, "roll")] = roll
    setpoint = jnp.asarray([tip_xy_mm[0] * _MM, tip_xy_mm[1] * _MM, roll], jnp.float32)
    data = state.data.replace(
        qpos=jnp.asarray(qpos, state.data.qpos.dtype),
        qvel=jnp.zeros_like(state.data.qvel),
        ctrl=env.ctrl_for(setpoint, jnp.float32(math.radians(DIMS.instrument.jaw_open_deg))).astype(
            state.data.ctrl.dtype
        ),
    )
    data = jit_forward(data)
    d, angle = env.measure(data)
    return state.replace(data=data, setpoint=setpoint, distance_mm=d, angle_error_deg=angle)


def grasp_pose(env, state, side: int, outward_mm: float = 0.0, roll_offset_deg: float = 0.0):
    """Tip position (mm) and roll for a grasp of a wall: over its midpoint, jaws across it."""
    mids, normals = walls_world(env, state)
    tip = mids[side] + outward_mm * normals[side]
    roll = math.atan2(normals[side, 1], normals[side, 0]) + math.radians(roll_offset_deg)
    return tip, (roll + math.pi / 2) % math.pi - math.pi / 2  # the same jaw axis, within [-90, 90) degrees


def assert_states_equal(a, b, exact: bool = True):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        x, y = np.asarray(x), np.asarray(y)
        if exact or not np.issubdtype(x.dtype, np.floating):
            np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5)


@pytest.fixture(scope="module")
def start(jit_reset):
    return jit_reset(jax.random.key(0))


@pytest.fixture(scope="module")
def goal(env, jit_forward, jit_step, start):
    """(state at the goal before the step, the state after one no-op step there)."""
    tip, roll = grasp_pose(env, start, side=0)
    before = place_tool(env, jit_forward, start, tip, roll)
    return before, jit_step(before, act(13))


# ----------------------------------------------------------------------------------------
# Smoke test
# ----------------------------------------------------------------------------------------
def test_smoke(env, jit_reset, jit_step):
    key = jax.random.key(42)
    shapes = jax.eval_shape(env.reset, key)
    assert shapes.obs.shape == (64, 64, 4) and shapes.obs.dtype == jnp.uint8
    state = jit_reset(key)
    assert state.obs.shape == shapes.obs.shape and state.obs.dtype == shapes.obs.dtype
    for action in (0, 26, 13, 7, 19, 14):
        state = jit_step(state, act(action))
        assert state.obs.shape == (64, 64, 4) and state.obs.dtype == jnp.uint8
        for value in (state.distance_mm, state.angle_error_deg, state.reward):
            assert np.isfinite(np.asarray(value)), value
        assert np.all(np.isfinite(np.asarray(state.data.qpos)))
        assert 0.0 <= float(state.angle_error_deg) <= 90.0 and float(state.distance_mm) >= 0.0
    assert int(state.step_count) == 6
    assert env.num_actions == NUM_ACTIONS == 27
    assert env.actions.shape == (27, 3)


# ----------------------------------------------------------------------------------------
# Reset
# ----------------------------------------------------------------------------------------
def test_reset_start_state(env, jit_reset):
    positions, yaws = set(), []
    for seed in range(8):
        state = jit_reset(jax.random.key(seed))
        position = int(state.position)
        assert position in (1, 2, 3)
        positions.add(position)
        # The ring sits on the peg of its position, upright, on the board.
        peg = env.mj_model.geom(f"peg_{LAYOUT.positions[position - 1]}")
        centre, _ = ring_pose(env, state)
        np.testing.assert_allclose(centre, peg.pos[:2] / _MM, atol=1e-3)
        ring_xmat = np.asarray(state.data.xmat[env.mj_model.body(scene.RING_BODY).id]).reshape(3, 3)
        assert ring_xmat[2, 2] == pytest.approx(1.0, abs=1e-5)
        yaws.append(ring_yaw(env, state))
        # The tip lies in region A at the fixed height, the setpoint on it.
        tip = tip_mm(env, state)
        x0, y0, x1, y1 = LAYOUT.region_a
        assert x0 <= tip[0] <= x1 and y0 <= tip[1] <= y1, tip
        assert tip[2] == pytest.approx(LAYOUT.tip_height, abs=1e-3)
        np.testing.assert_allclose(np.asarray(state.setpoint[:2]) / _MM, tip[:2], atol=1e-3)
        np.testing.assert_allclose(float(state.setpoint[2]), float(state.data.qpos[qpos_index(env, "roll")]))
        assert abs(float(state.setpoint[2])) <= math.pi / 2 + 1e-6
        # The first state of an episode.
        assert int(state.step_count) == 0 and float(state.reward) == 0.0
        assert not bool(state.terminated) and not bool(state.truncated) and not bool(state.done)
        obs = np.asarray(state.obs)
        for k in range(1, obs.shape[-1]):
            np.testing.assert_array_equal(obs[..., k], obs[..., 0])
        assert obs.std() > 0  # not a blank frame
        # Its metrics are those of its physics.
        d, angle = env.measure(state.data)
        assert float(state.distance_mm) == pytest.approx(float(d)) and float(d) > 10.0
        assert float(state.angle_error_deg) == pytest.approx(float(angle))
    assert len(positions) >= 2
    differences = np.abs(np.subtract.outer(yaws, yaws))[np.triu_indices(len(yaws), 1)]
    assert differences.min() > 1e-3, yaws


def test_reproducible(jit_reset, jit_step):
    a, b = jit_reset(jax.random.key(11)), jit_reset(jax.random.key(11))
    assert_states_equal(a, b)
    assert_states_equal(jit_step(a, act(5)), jit_step(b, act(5)))
    c = jit_reset(jax.random.key(12))
    assert not np.array_equal(np.asarray(a.data.qpos), np.asarray(c.data.qpos))


# ----------------------------------------------------------------------------------------
# Step
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("action", [0, 4, 8, 10, 13, 16, 18, 22, 26])
def test_step_moves_tip_and_rewards(env, jit_step, start, action):
    low, high = setpoint_bounds(env)
    expected_setpoint = np.clip(np.asarray(start.setpoint, np.float64) + action_steps(env)[action], low, high)
    state = jit_step(start, act(action))
    np.testing.assert_allclose(np.asarray(state.setpoint), expected_setpoint, atol=1e-6)
    moved = tip_mm(env, state) - tip_mm(env, start)
    expected_move = (expected_setpoint[:2] - np.asarray(start.setpoint[:2], np.float64)) / _MM
    assert np.abs(moved[:2] - expected_move).max() <= SERVO_LAG_MM, (moved, expected_move)
    assert abs(moved[2]) < 0.05  # the height stays fixed
    roll = float(state.data.qpos[qpos_index(env, "roll")])
    assert abs(roll - expected_setpoint[2]) < math.radians(2.0)
    # The reward is Eq. 1 of the previous and the new metrics, which are those of the physics.
    expected = paper_reward(
        np.asarray(start.distance_mm),
        np.asarray(state.distance_mm),
        np.asarray(start.angle_error_deg),
        np.asarray(state.angle_error_deg),
    )
    assert float(state.reward) == pytest.approx(float(expected), rel=1e-4, abs=1e-4)
    d, angle = env.measure(state.data)
    assert float(state.distance_mm) == pytest.approx(float(d), abs=1e-4)
    assert float(state.angle_error_deg) == pytest.approx(float(angle), abs=1e-4)
    assert int(state.step_count) == 1 and not bool(state.done)
    assert np.isfinite(float(state.reward))
    # The tip settles on its setpoint.
    settled = jit_step(state, act(13))
    np.testing.assert_allclose(tip_mm(env, settled)[:2], expected_setpoint[:2] / _MM, atol=0.05)


def test_step_towards_ring_is_rewarded(env, jit_step, start):
    """The ring is at -x of region A: -dx brings the tip closer (positive reward), +dx away."""
    assert ring_pose(env, start)[0][0] < tip_mm(env, start)[0]
    closer = jit_step(start, act(4))  # (-dx, 0, 0)
    away = jit_step(jit_step(start, act(13)), act(22))  # settle first, then (+dx, 0, 0)
    assert float(closer.distance_mm) < float(start.distance_mm) and float(closer.reward) > 0
    assert float(away.reward) < 0


def test_observation_stack_shifts(env, jit_step, start):
    state = jit_step(start, act(4))
    obs, previous = np.asarray(state.obs), np.asarray(start.obs)
    np.testing.assert_array_equal(obs[..., :-1], previous[..., 1:])
    assert not np.array_equal(obs[..., -1], obs[..., -2])  # the tool moved 6 mm in the image
    np.testing.assert_array_equal(obs[..., -1], np.asarray(env.render(state.data)))


class _OneGrayLevel:
    """An observation renderer (`Renderer.frame`'s signature) whose every frame is gray level 7."""

    def __init__(self, env):
        self.size, self.ngeom = env.config.render.image_size, env.mj_model.ngeom

    def frame(self, geom_xpos, geom_xmat):
        assert geom_xpos.shape == (self.ngeom, 3) and geom_xmat.shape == (self.ngeom, 3, 3)
        return jnp.full((self.size, self.size), 7, jnp.uint8)


def test_an_env_observed_through_another_renderer_steps_and_resets_with_its_frames(env, jit_step, start):
    gray = env.with_observation_renderer(_OneGrayLevel(env))
    assert isinstance(gray.observation_renderer, _OneGrayLevel) and gray.mjx_model is env.mjx_model
    stepped = jax.jit(gray.step)(start, act(4))
    assert np.all(np.asarray(stepped.obs[..., -1]) == 7)
    np.testing.assert_array_equal(np.asarray(stepped.obs[..., :-1]), np.asarray(start.obs[..., 1:]))
    ours = jit_step(start, act(4))  # the same physics and reward: only the frames differ
    np.testing.assert_array_equal(np.asarray(stepped.data.qpos), np.asarray(ours.data.qpos))
    assert float(stepped.reward) == float(ours.reward)
    assert np.all(np.asarray(gray.reset(jax.random.key(0)).obs) == 7)
    # This env is unchanged: its own renderer, its own frames.
    assert env.observation_renderer is not gray.observation_renderer
    assert not np.all(np.asarray(env.reset(jax.random.key(0)).obs) == 7)


def test_base_data_is_the_model_at_rest_that_starts_are_written_into(env, start):
    base = env.base_data
    np.testing.assert_array_equal(np.asarray(base.qpos), env.mj_model.qpos0.astype(base.qpos.dtype))
    assert not np.any(np.asarray(base.geom_xpos))  # nothing computed
    assert jax.tree.structure(base) == jax.tree.structure(start.data)
    for ours, theirs in zip(jax.tree.leaves(base), jax.tree.leaves(start.data), strict=True):
        assert (ours.shape, ours.dtype) == (theirs.shape, theirs.dtype)


def test_workspace_clamps(env, jit_step, start):
    """Repeated +dx, +dy, +roll, then -dx, -dy, -roll: the tool stops at the bounds, never beyond."""
    to_mm_deg = np.array([1 / _MM, 1 / _MM, 180.0 / math.pi])
    low, high = (bound * to_mm_deg for bound in setpoint_bounds(env))  # mm, mm, degrees
    overshoot = 0.005 * np.asarray(env.actions[26], np.float64)  # servo overshoot: under 0.5% of a step
    state = start
    # Enough steps for the roll to cross its whole range (+-270 degrees, 10 per step) each way.
    for action, steps in ((26, 38), (0, 58)):
        for _ in range(steps):
            state = jit_step(state, act(action))
            setpoint = np.asarray(state.setpoint, np.float64) * to_mm_deg
            assert np.all(setpoint >= low - 1e-3) and np.all(setpoint <= high + 1e-3), setpoint
            tip = tip_mm(env, state)
            pose = np.array([tip[0], tip[1], math.degrees(float(state.data.qpos[qpos_index(env, "roll")]))])
            assert np.all(pose <= high + overshoot) and np.all(pose >= low - overshoot), pose
            assert not bool(state.done)  # clamped, not ended
        bound = high if action == 26 else low
        np.testing.assert_allclose(setpoint, bound, atol=1e-3)
        np.testing.assert_allclose(pose, bound, atol=0.05)
    assert int(state.step_count) == 96


def test_roll_changes_angle_error(env, jit_step, start):
    state = jit_step(jit_step(start, act(14)), act(13))  # +10 degrees of roll, then settle
    roll0 = float(start.data.qpos[qpos_index(env, "roll")])
    roll1 = float(state.data.qpos[qpos_index(env, "roll")])
    assert math.degrees(roll1 - roll0) == pytest.approx(10.0, abs=0.2)
    np.testing.assert_allclose(tip_mm(env, state)[:2], tip_mm(env, start)[:2], atol=0.01)
    change = float(state.angle_error_deg) - float(start.angle_error_deg)
    assert abs(change) > 5.0
    # The measured error is the folded angle between the jaws and the grasped wall's normal.
    _, expected = predicted_errors(env, state, np.asarray(state.setpoint, np.float64)[None])
    assert float(state.angle_error_deg) == pytest.approx(float(expected[0]), abs=0.2)
    # Rolling back undoes it.
    back = jit_step(jit_step(state, act(12)), act(13))
    assert float(back.angle_error_deg) == pytest.approx(float(start.angle_error_deg), abs=0.2)
    assert float(jit_step(start, act(13)).angle_error_deg) == pytest.approx(float(start.angle_error_deg), abs=0.05)


def test_out_of_range_action_clipped_under_jit(jit_step, start):
    assert_states_equal(jit_step(start, act(99)), jit_step(start, act(26)))
    assert_states_equal(jit_step(start, act(27)), jit_step(start, act(26)))
    assert_states_equal(jit_step(start, act(-5)), jit_step(start, act(0)))


@pytest.mark.parametrize("action", [27, -1, 100, 1.0, 13.0, np.float32(2.0), np.array([3, 27])])
def test_checked_step_rejects_bad_actions(env, start, action):
    with pytest.raises(ValueError, match=r"^action:"):
        env.checked_step(start, action)


@pytest.mark.parametrize("actions", [[0, 99], [-1, 0], [0.0, 1.0], np.array([26, 27])])
def test_checked_batch_step_rejects_bad_actions(env, start, actions):
    with pytest.raises(ValueError, match=r"^action:"):
        env.checked_batch_step(start, actions)


# ----------------------------------------------------------------------------------------
# Episode ends
# ----------------------------------------------------------------------------------------
def test_terminates_at_goal(env, goal):
    before, after = goal
    assert float(before.distance_mm) < 0.1 and float(before.angle_error_deg) < 0.1
    assert bool(after.terminated) and not bool(after.truncated) and bool(after.done)
    assert float(after.distance_mm) < 0.5 and float(after.angle_error_deg) < 0.5
    expected = paper_reward(
        np.asarray(before.distance_mm),
        np.asarray(after.distance_mm),
        np.asarray(before.angle_error_deg),
        np.asarray(after.angle_error_deg),
    )
    assert float(after.reward) == pytest.approx(float(expected), abs=1e-4)
    # The call that ends an episode returns its true last observation.
    np.testing.assert_array_equal(np.asarray(after.obs[..., :-1]), np.asarray(before.obs[..., 1:]))
    np.testing.assert_array_equal(np.asarray(after.obs[..., -1]), np.asarray(env.render(after.data)))
    assert int(after.step_count) == int(before.step_count) + 1


@pytest.mark.parametrize(
    ("side", "outward_mm", "roll_offset_deg", "success"),
    [
        (1, 0.0, 0.0, True),
        (2, 0.0, 0.0, True),
        (0, 9.0, 0.0, True),  # d <= 10 mm ...
        (0, 11.0, 0.0, False),
        (0, 0.0, 4.0, True),  # ... and the angle error <= 5 degrees
        (0, 0.0, -4.0, True),
        (0, 0.0, 6.0, False),
        (0, 0.0, -6.0, False),
        (0, 0.0, 30.0, False),
        (1, 0.0, 90.0, False),
        (0, -3.0, 0.0, True),  # inside the ring, still nearest to wall 0
    ],
)
def test_success_criterion(env, jit_forward, jit_step, start, side, outward_mm, roll_offset_deg, success):
    tip, roll = grasp_pose(env, start, side, outward_mm, roll_offset_deg)
    state = jit_step(place_tool(env, jit_forward, start, tip, roll), act(13))
    assert float(state.distance_mm) == pytest.approx(abs(outward_mm), abs=0.05)
    assert float(state.angle_error_deg) == pytest.approx(abs(roll_offset_deg) % 180.0, abs=0.05)
    assert bool(state.terminated) is success
    assert not bool(state.truncated)


@pytest.mark.parametrize("seed", [0, 7, 11])
def test_greedy_oracle_reaches_goal(env, jit_reset, jit_step, seed):
    """A greedy one-step lookahead over the 27 actions (on setpoints) ends the episode successfully."""
    low, high = setpoint_bounds(env)
    steps = action_steps(env)
    state = jit_reset(jax.random.key(seed))
    total = 0.0
    max_steps = env.config.max_steps
    for _ in range(max_steps):
        candidates = np.clip(np.asarray(state.setpoint, np.float64) + steps, low, high)
        d, angle = predicted_errors(env, state, candidates)
        state = jit_step(state, act(int(np.argmin(d + 0.5 * angle))))
        total += float(state.reward)
        if bool(state.done):
            break
    assert bool(state.terminated) and not bool(state.truncated)
    assert int(state.step_count) < max_steps
    assert float(state.distance_mm) <= 10.0 and float(state.angle_error_deg) <= 5.0
    assert total > 0


def test_truncates_after_max_steps(env, short_env, short_jit_step, start):
    assert short_env.config.max_steps == 3
    state = start  # the default env's states have the same structure
    for count in (1, 2):
        state = short_jit_step(state, act(13))
        assert int(state.step_count) == count and not bool(state.done)
    state = short_jit_step(state, act(13))
    assert int(state.step_count) == 3
    assert bool(state.truncated) and not bool(state.terminated) and bool(state.done)
    # The next call starts a new episode.
    fresh = short_jit_step(state, act(13))
    assert int(fresh.step_count) == 0 and not bool(fresh.done) and float(fresh.reward) == 0.0


def test_success_on_last_step_is_termination_not_truncation(env, jit_forward, short_jit_step, start):
    tip, roll = grasp_pose(env, start, side=0)
    at_goal = place_tool(env, jit_forward, start, tip, roll).replace(step_count=jnp.asarray(2, jnp.int32))
    state = short_jit_step(at_goal, act(13))
    assert int(state.step_count) == 3
    assert bool(state.terminated) and not bool(state.truncated)


def test_next_step_auto_reset(env, jit_step, goal):
    _, done = goal
    assert bool(done.done)
    fresh = jit_step(done, act(13))
    assert int(fresh.step_count) == 0 and float(fresh.reward) == 0.0
    assert not bool(fresh.done) and not bool(fresh.terminated) and not bool(fresh.truncated)
    assert abs(ring_yaw(env, fresh) - ring_yaw(env, done)) > 1e-3  # a new random start
    assert int(fresh.position) in (1, 2, 3)
    tip = tip_mm(env, fresh)
    x0, y0, x1, y1 = LAYOUT.region_a
    assert x0 <= tip[0] <= x1 and y0 <= tip[1] <= y1
    assert tip[2] == pytest.approx(LAYOUT.tip_height, abs=1e-3)
    np.testing.assert_allclose(np.asarray(fresh.data.qvel), 0.0, atol=1e-6)
    obs = np.asarray(fresh.obs)
    for k in range(1, obs.shape[-1]):
        np.testing.assert_array_equal(obs[..., k], obs[..., 0])
    np.testing.assert_array_equal(obs[..., 0], np.asarray(env.render(fresh.data)))
    d, angle = env.measure(fresh.data)
    assert float(fresh.distance_mm) == pytest.approx(float(d)) and float(fresh.angle_error_deg) == pytest.approx(
        float(angle)
    )
    assert not np.array_equal(jax.random.key_data(fresh.rng), jax.random.key_data(done.rng))
    # The action of the resetting call is ignored.
    assert_states_equal(jit_step(done, act(0)), fresh)
    assert_states_equal(jit_step(done, act(26)), fresh)
    # The new episode runs on normally, and the one after it differs again.
    assert int(jit_step(fresh, act(13)).step_count) == 1
    second = jit_step(fresh.replace(terminated=jnp.asarray(True)), act(13))
    assert abs(ring_yaw(env, second) - ring_yaw(env, fresh)) > 1e-3


def test_a_finished_state_steps_to_the_reset_of_its_key(env, jit_reset, jit_step):
    """`finished(key)` draws and renders nothing; its next step is `reset(key)`, whatever the
    action (the servo instrument: its whole mjx.Data too; two programs may round a pose's
    last bit apart)."""
    key = jax.random.key(21)
    finished = jax.jit(env.finished)(key)  # jitted, as the programs that start from it make it
    assert bool(finished.done) and not np.asarray(finished.obs).any()
    shapes = jax.eval_shape(env.reset, key)
    assert jax.tree.structure(finished) == jax.tree.structure(shapes)
    assert jax.tree.map(jax.typeof, finished) == jax.tree.map(jax.typeof, shapes)  # dtypes, weak types
    for action in (0, 26):
        assert_states_equal(jit_step(finished, act(action)), jit_reset(key), exact=False)


# ----------------------------------------------------------------------------------------
# Batches and measurements
# ----------------------------------------------------------------------------------------
def test_batch_matches_single(env, jit_reset, jit_step, jit_batch_reset_step):
    key = jax.random.key(7)
    actions = jnp.asarray([0, 13, 26], jnp.int32)
    batch, stepped = jit_batch_reset_step(key, actions)
    assert batch.obs.shape == (3, 64, 64, 4) and batch.distance_mm.shape == (3,)
    for i, k in enumerate(jax.random.split(key, 3)):
        single = jit_reset(k)
        assert_states_equal(jax.tree.map(lambda x, i=i: x[i], batch), single, exact=False)
        assert_states_equal(jax.tree.map(lambda x, i=i: x[i], stepped), jit_step(single, actions[i]), exact=False)
    assert len(set(np.asarray(batch.distance_mm).round(3).tolist())) == 3  # independent starts


def test_measure_mjx_equals_mujoco(env, jit_reset, jit_forward, start):
    rng = np.random.default_rng(5)
    states = [jit_reset(jax.random.key(seed)) for seed in (0, 1, 2)]
    for x, y, roll in zip(rng.uniform(-30, 55, 4), rng.uniform(-28, 28, 4), rng.uniform(-2, 2, 4), strict=True):
        states.append(place_tool(env, jit_forward, start, (x, y), roll))
    mj_data = mujoco.MjData(env.mj_model)
    for state in states:
        mj_data.qpos[:] = np.asarray(state.data.qpos, np.float64)
        mujoco.mj_forward(env.mj_model, mj_data)
        d_mjx, angle_mjx = env.measure(state.data)
        d_c, angle_c = env.measure(mj_data)
        assert float(d_mjx) == pytest.approx(float(d_c), abs=1e-3)
        assert float(angle_mjx) == pytest.approx(float(angle_c), abs=1e-2)
        assert float(state.distance_mm) == pytest.approx(float(d_c), abs=1e-3)
        assert float(state.angle_error_deg) == pytest.approx(float(angle_c), abs=1e-2)
        # ... and both agree with the geometry read straight from the MJCF.
        tip = mj_data.site(scene.TIP_SITE).xpos
        roll = mj_data.qpos[qpos_index(env, "roll")]
        d_ref, angle_ref = predicted_errors(env, state, np.array([[tip[0], tip[1], roll]]))
        assert float(d_c) == pytest.approx(float(d_ref[0]), abs=1e-3)
        assert float(angle_c) == pytest.approx(float(angle_ref[0]), abs=1e-2)


def test_no_retrace(jit_reset, jit_step, jit_forward):
    """Every test above reused one compile of each function (no weak types, no shape changes)."""
    for function in (jit_reset, jit_step, jit_forward):
        if not hasattr(function, "_cache_size"):
            pytest.skip("this jax version does not expose a jitted function's cache size")
        assert function._cache_size() <= 1


# ----------------------------------------------------------------------------------------
# The kinematic instrument (EnvConfig.instrument="kinematic") against the servos
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def kinematic_env():
    return make_env(EnvConfig(instrument="kinematic"))


def test_kinematic_instrument_reaches_its_setpoint_exactly(kinematic_env):
    step = jax.jit(kinematic_env.step)
    state = jax.jit(kinematic_env.reset)(jax.random.key(3))
    for action in (0, 26, 14, 19):
        state = step(state, act(action))
        tip = tip_mm(kinematic_env, state)
        np.testing.assert_allclose(tip[:2], np.asarray(state.setpoint[:2]) / _MM, atol=1e-3)
        assert tip[2] == pytest.approx(LAYOUT.tip_height, abs=1e-3)
        roll = float(state.qpos[qpos_index(kinematic_env, "roll")])
        assert roll == pytest.approx(float(state.setpoint[2]), abs=1e-6)


def test_kinematic_instrument_follows_the_servo_episodes(env, jit_reset, jit_step, kinematic_env):
    """Random episodes on both models: d and the angle within the servo's lag, the same
    episode ends, nearly the same pixels (only the tool's outline moves by its lag)."""
    kinematic_step = jax.jit(kinematic_env.step)
    rng = np.random.default_rng(0)
    distance_gap, angle_gap, equal_pixels = 0.0, 0.0, []
    for seed in range(4):
        servo = kinematic = jit_reset(jax.random.key(seed))
        for action in rng.integers(0, NUM_ACTIONS, 25):
            servo, kinematic = jit_step(servo, act(action)), kinematic_step(kinematic, act(action))
            distance_gap = max(distance_gap, abs(float(servo.distance_mm) - float(kinematic.distance_mm)))
            angle_gap = max(angle_gap, abs(float(servo.angle_error_deg) - float(kinematic.angle_error_deg)))
            equal_pixels.append(np.mean(np.asarray(servo.obs) == np.asarray(kinematic.obs)))
            assert bool(servo.terminated) == bool(kinematic.terminated)
            assert bool(servo.truncated) == bool(kinematic.truncated)
            np.testing.assert_array_equal(np.asarray(servo.setpoint), np.asarray(kinematic.setpoint))
    assert 0.0 < distance_gap < SERVO_LAG_MM, distance_gap
    assert angle_gap < 0.5, angle_gap  # degrees
    assert np.mean(equal_pixels) > 0.97, np.mean(equal_pixels)


def test_kinematic_state_is_qpos_and_the_episode_not_physics(env, kinematic_env):
    """The kinematic model's State carries qpos and the episode's fields, no mjx.Data: what a
    batch of envs keeps in memory, apart from the frames, is a few hundred bytes per env."""
    servo_state = jax.eval_shape(env.reset, jax.random.key(0))
    state = jax.eval_shape(kinematic_env.reset, jax.random.key(0))
    assert state.data is None and state.qpos.shape == (env.mj_model.nq,)

    def state_bytes(tree):
        leaves = jax.tree.leaves(tree.replace(obs=None))
        return sum(
            x.size * (x.dtype.itemsize if not jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else 8)
            for x in leaves
        )

    print(f"\nbytes per env besides the frames: kinematic {state_bytes(state)}, servo {state_bytes(servo_state)}")
    assert state_bytes(state) < 200 < 10 * 200 < state_bytes(servo_state)


def test_kinematic_poses_equal_mujocos_kinematics_of_its_qpos(kinematic_env):
    """`env.physics` of a stepped kinematic state: MuJoCo (C)'s mj_kinematics of the same qpos,
    and the frame the step pushed is the full renderer's frame of those poses."""
    env = kinematic_env
    state = jax.jit(env.reset)(jax.random.key(5))
    step = jax.jit(env.step)
    for action in (3, 17, 22):
        state = step(state, act(action))
    physics = env.physics(state)
    data = mujoco.MjData(env.mj_model)
    data.qpos[:] = np.asarray(state.qpos)
    mujoco.mj_kinematics(env.mj_model, data)
    np.testing.assert_allclose(np.asarray(physics.geom_xpos), data.geom_xpos, atol=1e-6)
    np.testing.assert_allclose(np.asarray(physics.geom_xmat).reshape(-1, 9), data.geom_xmat, atol=1e-6)
    full = env.renderer.frame(
        jnp.asarray(data.geom_xpos, jnp.float32), jnp.asarray(data.geom_xmat, jnp.float32).reshape(-1, 3, 3)
    )
    np.testing.assert_array_equal(np.asarray(state.obs[..., -1]), np.asarray(full))


def test_kinematic_step_resets_only_the_done_envs(kinematic_env):
    """In a batch where some episodes are done, those start again from their own key's draw
    (`sample_start`) and the others move on from their qpos: the ring stays where it was."""
    env = kinematic_env
    states = jax.jit(env.batch_reset, static_argnums=1)(jax.random.key(8), 4)
    batch_step = jax.jit(env.batch_step)
    # A batch of finished episodes steps to the batch reset of their key.
    assert_states_equal(batch_step(env.batch_finished(jax.random.key(8), 4), jnp.full(4, 5, jnp.int32)), states)
    done = np.array([True, False, True, False])
    states = states.replace(truncated=jnp.asarray(done))
    stepped = batch_step(states, jnp.full(4, 13, jnp.int32))
    ring = env.task.geometry.ring_qpos
    for k in range(4):
        if done[k]:
            _, start = jax.random.split(states.rng[k])
            qpos, setpoint, position = env.sample_start(start)
            np.testing.assert_allclose(np.asarray(stepped.qpos[k]), np.asarray(qpos), atol=1e-6)  # compiled sin, cos
            np.testing.assert_allclose(np.asarray(stepped.setpoint[k]), np.asarray(setpoint), atol=1e-6)
            assert int(stepped.step_count[k]) == 0 and int(stepped.position[k]) == int(position)
        else:
            np.testing.assert_array_equal(
                np.asarray(stepped.qpos[k, ring : ring + 7]), np.asarray(states.qpos[k, ring : ring + 7])
            )
            assert int(stepped.step_count[k]) == 1
