"""The task's pure functions: the action table, the paper's reward (Eq. 1), the grasp geometry.

All reference values are computed by hand; nothing here compiles an environment.
"""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_peg import NUM_ACTIONS, action_table, paper_reward
from mjx_peg.dimensions import RingDimensions
from mjx_peg.task import D_THRESHOLD_MM, _push_frame_in_words, grasp_errors, grasp_offset, ring_sides


# ----------------------------------------------------------------------------------------
# Action table
# ----------------------------------------------------------------------------------------
def test_action_table_shape_and_dtype():
    table = action_table()
    assert NUM_ACTIONS == 27
    assert table.shape == (NUM_ACTIONS, 3)
    assert np.issubdtype(table.dtype, np.floating)


def test_action_table_index_order():
    """Row i = 9 * ix + 3 * iy + iroll, each index meaning (-step, 0, +step)."""
    table = action_table()
    sign = (-1.0, 0.0, 1.0)
    for ix, iy, iroll in itertools.product(range(3), repeat=3):
        i = 9 * ix + 3 * iy + iroll
        np.testing.assert_array_equal(table[i], [6.0 * sign[ix], 8.0 * sign[iy], 10.0 * sign[iroll]], err_msg=f"{i}")


@pytest.mark.parametrize(
    ("index", "expected"),
    [
        (0, (-6, -8, -10)),
        (1, (-6, -8, 0)),
        (2, (-6, -8, 10)),
        (4, (-6, 0, 0)),
        (10, (0, -8, 0)),
        (12, (0, 0, -10)),
        (13, (0, 0, 0)),
        (14, (0, 0, 10)),
        (16, (0, 8, 0)),
        (22, (6, 0, 0)),
        (26, (6, 8, 10)),
    ],
)
def test_action_table_rows(index, expected):
    """A few rows of the README's table, written out."""
    np.testing.assert_array_equal(action_table()[index], expected)


def test_action_table_rows_are_distinct_and_symmetric():
    table = action_table()
    assert len({tuple(row) for row in table}) == NUM_ACTIONS
    # Action 26 - i is the opposite move of action i.
    np.testing.assert_array_equal(table[::-1], -table)


def test_action_table_custom_steps():
    table = action_table(dx_mm=2.5, dy_mm=1.0, droll_deg=45.0)
    assert table.shape == (NUM_ACTIONS, 3)
    np.testing.assert_array_equal(table[0], [-2.5, -1.0, -45.0])
    np.testing.assert_array_equal(table[13], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(table[26], [2.5, 1.0, 45.0])
    np.testing.assert_array_equal(table[9 * 2 + 3 * 0 + 1], [2.5, -1.0, 0.0])
    np.testing.assert_array_equal(np.unique(table[:, 0]), [-2.5, 0.0, 2.5])
    np.testing.assert_array_equal(np.unique(table[:, 1]), [-1.0, 0.0, 1.0])
    np.testing.assert_array_equal(np.unique(table[:, 2]), [-45.0, 0.0, 45.0])


# ----------------------------------------------------------------------------------------
# Reward (Eq. 1)
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("d_t", "d_next", "a_t", "a_next", "expected"),
    [
        # Distance regime (d_next > 10): (d_t - d_next) |d_t - d_next|; angles ignored.
        (30.0, 20.0, 50.0, 50.0, 100.0),
        (20.0, 30.0, 50.0, 50.0, -100.0),  # moving away is punished
        (13.0, 10.5, 10.0, 80.0, 6.25),  # angle got worse, but d_next > 10 rewards distance
        (12.0, 12.0, 40.0, 0.0, 0.0),
        (10.1, 11.1, 0.0, 0.0, -1.0),
        # Angle regime (d_next <= 10): (a_t - a_next) |a_t - a_next|; distances ignored.
        (12.0, 10.0, 40.0, 30.0, 100.0),  # exactly at the threshold: angle regime
        (11.0, 5.0, 30.0, 40.0, -100.0),  # turning away is punished
        (9.0, 2.0, 25.0, 25.0, 0.0),  # d improved a lot, angle unchanged: nothing
        (3.0, 8.0, 7.5, 5.0, 6.25),  # d got worse inside the threshold: still angle
        (5.0, 0.0, 90.0, 0.0, 8100.0),
    ],
)
def test_paper_reward_hand_computed(d_t, d_next, a_t, a_next, expected):
    assert float(paper_reward(d_t, d_next, a_t, a_next)) == pytest.approx(expected, abs=1e-9)


def test_paper_reward_threshold_constant_and_custom():
    assert D_THRESHOLD_MM == 10.0
    # d_next = 15: distance regime with the default threshold, angle regime with 20.
    assert float(paper_reward(17.0, 15.0, 30.0, 27.0)) == pytest.approx(4.0)
    assert float(paper_reward(17.0, 15.0, 30.0, 27.0, d_threshold=20.0)) == pytest.approx(9.0)
    assert float(paper_reward(17.0, 15.0, 30.0, 27.0, d_threshold=15.0)) == pytest.approx(9.0)


def test_paper_reward_numpy_inputs_give_numpy():
    r = paper_reward(np.float32(30.0), np.float32(20.0), np.float32(0.0), np.float32(0.0))
    assert not isinstance(r, jax.Array)
    assert float(r) == pytest.approx(100.0)


def test_paper_reward_jax_inputs_and_jit():
    args = (jnp.float32(30.0), jnp.float32(20.0), jnp.float32(40.0), jnp.float32(35.0))
    r = paper_reward(*args)
    assert isinstance(r, jax.Array)
    assert float(r) == pytest.approx(100.0)
    assert float(jax.jit(paper_reward)(*args)) == pytest.approx(100.0)
    # One jax input among numpy ones is enough.
    assert float(paper_reward(30.0, jnp.float32(8.0), 40.0, 35.0)) == pytest.approx(25.0)


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax"])
def test_paper_reward_elementwise(xp):
    d_t = xp.asarray([30.0, 20.0, 12.0, 11.0, 9.0])
    d_next = xp.asarray([20.0, 30.0, 10.0, 5.0, 10.5])
    a_t = xp.asarray([50.0, 50.0, 40.0, 30.0, 60.0])
    a_next = xp.asarray([10.0, 10.0, 30.0, 40.0, 0.0])
    r = paper_reward(d_t, d_next, a_t, a_next)
    assert r.shape == (5,)
    np.testing.assert_allclose(np.asarray(r), [100.0, -100.0, 100.0, -100.0, -2.25], rtol=1e-6)


def test_paper_reward_sign_follows_improvement():
    rng = np.random.default_rng(0)
    d_t, d_next = rng.uniform(0, 80, 200), rng.uniform(0, 80, 200)
    a_t, a_next = rng.uniform(0, 90, 200), rng.uniform(0, 90, 200)
    r = paper_reward(d_t, d_next, a_t, a_next)
    far = d_next > 10.0
    np.testing.assert_array_equal(np.sign(r[far]), np.sign(d_t - d_next)[far])
    np.testing.assert_array_equal(np.sign(r[~far]), np.sign(a_t - a_next)[~far])
    np.testing.assert_allclose(np.abs(r[far]), (d_t - d_next)[far] ** 2)


# ----------------------------------------------------------------------------------------
# Grasp geometry
# ----------------------------------------------------------------------------------------
def _unit(deg: float) -> np.ndarray:
    return np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])


def _rot(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s], [s, c]])


SQUARE_MIDPOINTS = np.array([[10.0, 0.0], [0.0, 10.0], [-10.0, 0.0], [0.0, -10.0]])
"""A hand-made square ring: wall midpoints 10 mm from its centre ..."""
SQUARE_NORMALS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
"""... with outward normals along +x, +y, -x, -y."""
CENTRE = np.array([100.0, 50.0])


def _errors(tip, jaw_deg, yaw_deg=0.0, midpoints=SQUARE_MIDPOINTS, normals=SQUARE_NORMALS, scale=1.0):
    d, angle, side = grasp_errors(
        np.asarray(tip, float), scale * _unit(jaw_deg), CENTRE, _rot(yaw_deg), midpoints, normals
    )
    return float(d), float(angle), int(side)


def test_ring_sides_of_triangle():
    ring = RingDimensions()
    midpoints, normals = ring_sides(ring)
    assert midpoints.shape == normals.shape == (3, 2)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(midpoints, axis=-1), ring.apothem)
    np.testing.assert_allclose(midpoints, ring.apothem * normals)
    np.testing.assert_allclose(normals[1], _unit(120.0), atol=1e-12)


def test_distance_is_to_nearest_wall_midpoint():
    # Tip 3 mm outside the +x wall's midpoint, 4 mm along the wall: d = 5.
    d, _, side = _errors(CENTRE + np.array([13.0, 4.0]), 0.0)
    assert side == 0 and d == pytest.approx(5.0, abs=1e-5)
    # Over the ring's centre every midpoint is 10 mm away.
    d, _, _ = _errors(CENTRE, 0.0)
    assert d == pytest.approx(10.0, abs=1e-5)
    # Random tips: d equals the brute-force minimum over the four midpoints.
    rng = np.random.default_rng(1)
    for tip in CENTRE + rng.uniform(-40.0, 40.0, (20, 2)):
        d, _, side = _errors(tip, 0.0)
        distances = np.linalg.norm(CENTRE + SQUARE_MIDPOINTS - tip, axis=-1)
        assert d == pytest.approx(distances.min(), abs=1e-4)
        assert side == int(np.argmin(distances))


def test_distance_follows_ring_rotation():
    # Rotated by 90 degrees, wall 0's midpoint lies at centre + (0, 10).
    d, angle, side = _errors(CENTRE + np.array([0.0, 10.0]), 90.0, yaw_deg=90.0)
    assert side == 0 and d == pytest.approx(0.0, abs=1e-4) and angle == pytest.approx(0.0, abs=1e-3)
    d, angle, side = _errors(CENTRE + np.array([0.0, 10.0]), 0.0, yaw_deg=90.0)
    assert angle == pytest.approx(90.0, abs=1e-3)


@pytest.mark.parametrize(
    ("jaw_deg", "expected"),
    [
        (0.0, 0.0),  # parallel to the +x wall's normal
        (180.0, 0.0),  # antiparallel: the jaws are symmetric
        (-180.0, 0.0),
        (360.0, 0.0),
        (90.0, 90.0),  # perpendicular: along the wall
        (-90.0, 90.0),
        (270.0, 90.0),
        (30.0, 30.0),
        (-30.0, 30.0),
        (150.0, 30.0),
        (210.0, 30.0),
        (-150.0, 30.0),
        (60.0, 60.0),
        (120.0, 60.0),
        (89.0, 89.0),
        (91.0, 89.0),
        (179.0, 1.0),
    ],
)
def test_angle_error_modulo_180(jaw_deg, expected):
    _, angle, side = _errors(CENTRE + np.array([11.0, 0.0]), jaw_deg)
    assert side == 0
    assert angle == pytest.approx(expected, abs=1e-3)
    assert 0.0 <= angle <= 90.0


def test_angle_error_ignores_axis_length():
    for scale in (1e-3, 1.0, 250.0):
        _, angle, _ = _errors(CENTRE + np.array([11.0, 0.0]), 30.0, scale=scale)
        assert angle == pytest.approx(30.0, abs=1e-3)


def test_angle_error_always_in_range():
    rng = np.random.default_rng(2)
    for jaw_deg, yaw_deg in rng.uniform(-720.0, 720.0, (50, 2)):
        _, angle, _ = _errors(CENTRE + np.array([0.0, -12.0]), jaw_deg, yaw_deg)
        assert 0.0 <= angle <= 90.0 + 1e-4


def test_side_selection_switches_as_tip_moves():
    """The jaws point along +x; wall 0's normal is +x, wall 1's is +y."""
    # Near wall 0: d to its midpoint, angle 0.
    d, angle, side = _errors(CENTRE + np.array([12.0, 2.0]), 0.0)
    assert side == 0 and d == pytest.approx(math.hypot(2.0, 2.0), abs=1e-4) and angle == pytest.approx(0.0, abs=1e-3)
    # Move the tip around the corner towards wall 1: the grasp point and the normal switch.
    d, angle, side = _errors(CENTRE + np.array([2.0, 12.0]), 0.0)
    assert side == 1 and d == pytest.approx(math.hypot(2.0, 2.0), abs=1e-4) and angle == pytest.approx(90.0, abs=1e-3)
    # Just either side of the diagonal, where both midpoints are equally far.
    _, _, side = _errors(CENTRE + np.array([6.1, 5.9]), 0.0)
    assert side == 0
    _, _, side = _errors(CENTRE + np.array([5.9, 6.1]), 0.0)
    assert side == 1
    # The far walls.
    assert _errors(CENTRE + np.array([-12.0, 0.0]), 0.0)[2] == 2
    assert _errors(CENTRE + np.array([0.0, -12.0]), 0.0)[2] == 3


def test_triangle_sides_switch_with_angle_errors():
    """On the FLS triangle the normals are 120 degrees apart: 60 degrees modulo 180."""
    midpoints, normals = ring_sides(RingDimensions())
    for side in range(3):
        tip = CENTRE + 1.5 * midpoints[side]
        d, angle, chosen = _errors(tip, 0.0, midpoints=midpoints, normals=normals)
        assert chosen == side
        assert d == pytest.approx(0.5 * RingDimensions().apothem, abs=1e-4)
        assert angle == pytest.approx([0.0, 60.0, 60.0][side], abs=1e-3)


def test_grasp_errors_under_jit_and_vmap():
    tips = jnp.asarray(CENTRE + np.array([[13.0, 4.0], [2.0, 12.0], [-12.0, 0.0]]), jnp.float32)

    def one(tip):
        return grasp_errors(
            tip,
            jnp.asarray(_unit(30.0)),
            jnp.asarray(CENTRE),
            jnp.eye(2),
            jnp.asarray(SQUARE_MIDPOINTS),
            jnp.asarray(SQUARE_NORMALS),
        )

    d, angle, side = jax.jit(jax.vmap(one))(tips)
    np.testing.assert_allclose(np.asarray(d), [5.0, math.hypot(2.0, 2.0), 2.0], atol=1e-4)
    np.testing.assert_allclose(np.asarray(angle), [30.0, 60.0, 30.0], atol=1e-3)
    np.testing.assert_array_equal(np.asarray(side), [0, 1, 2])


def test_grasp_offset_is_the_signed_form_of_the_grasp_errors():
    """Random tips, jaws and rings: |offset| is d, |signed angle| the angle error, the same wall;
    the sign says which way the jaws must turn (turning by minus it zeroes the error)."""
    midpoints, normals = ring_sides(RingDimensions())
    rng = np.random.default_rng(3)
    for _ in range(50):
        tip, ring = rng.uniform(-40, 40, 2), rng.uniform(-10, 10, 2)
        jaw, yaw = rng.uniform(-np.pi, np.pi, 2)
        rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        axis = np.array([np.cos(jaw), np.sin(jaw)])
        d, angle, side = grasp_errors(tip, axis, ring, rot, midpoints, normals)
        offset, signed, side_2 = grasp_offset(tip, axis, ring, rot, midpoints, normals)
        assert int(side) == int(side_2)
        assert float(np.linalg.norm(offset)) == pytest.approx(float(d), abs=1e-4)
        assert abs(float(signed)) == pytest.approx(float(angle), abs=1e-3)
        assert -90.0 <= float(signed) < 90.0
        turned = jaw - np.radians(float(signed))
        _, corrected, _ = grasp_errors(tip, np.array([np.cos(turned), np.sin(turned)]), ring, rot, midpoints, normals)
        assert float(corrected) == pytest.approx(0.0, abs=1e-3)


@pytest.mark.parametrize("stack", [2, 4])
def test_the_frame_push_under_jit_is_the_numpy_push(short_env, stack):
    """On JAX arrays a stack of 2 or 4 frames is pushed as one word per pixel (a byte shift):
    the same bytes as numpy's shift along the stack axis, and a fresh stack repeats the frame."""
    rng = np.random.default_rng(stack)
    obs = rng.integers(0, 256, (6, 5, 7, stack), dtype=np.uint8)
    frame = rng.integers(0, 256, (6, 5, 7), dtype=np.uint8)
    fresh = np.array([False, True, False, True, False, False])
    expected = np.where(
        fresh[:, None, None, None],
        np.repeat(frame[..., None], stack, axis=-1),
        np.concatenate([obs[..., 1:], frame[..., None]], axis=-1),
    )
    # The env's stack of 4 through the task; a stack of 2 through the same word push.
    push = short_env.task.push_frame if stack == short_env.observation_shape[-1] else _push_frame_in_words
    got = jax.jit(jax.vmap(push))(jnp.asarray(obs), jnp.asarray(frame), jnp.asarray(fresh))
    assert got.dtype == jnp.uint8 and got.shape == obs.shape
    np.testing.assert_array_equal(np.asarray(got), expected)
    if stack == short_env.observation_shape[-1]:
        np.testing.assert_array_equal(short_env.task.push_frame(obs, frame, fresh[:, None, None, None]), expected)
