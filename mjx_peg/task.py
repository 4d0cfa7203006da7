"""The coarse-control task: the action table, the grasp geometry and the paper's reward.

Everything here is a pure function of arrays and works on numpy and JAX inputs alike, so the
MJX environment, the CPU runtime and the tests share one definition.
"""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np

from mjx_peg.dimensions import RingDimensions

D_THRESHOLD_MM = 10.0
"""The paper's d_threshold: below it the reward switches from distance to angle."""


def action_table(dx_mm: float = 6.0, dy_mm: float = 8.0, droll_deg: float = 10.0) -> np.ndarray:
    """The discrete action set: a (27, 3) array of `[dx_mm, dy_mm, droll_deg]` per action.

    Action `i` is `3 * 3 * ix + 3 * iy + iroll` with each index in (0, 1, 2) meaning
    (-step, 0, +step): action 0 is (-dx, -dy, -droll), action 13 is (0, 0, 0).
    """
    steps = itertools.product((-dx_mm, 0.0, dx_mm), (-dy_mm, 0.0, dy_mm), (-droll_deg, 0.0, droll_deg))
    return np.array(list(steps), dtype=np.float32)


NUM_ACTIONS = 27


def paper_reward(d_t, d_next, dtheta_t, dtheta_next, d_threshold: float = D_THRESHOLD_MM):
    """Eq. 1 of the paper, elementwise on arrays (d in mm, angle errors in degrees).

    r = (d_t - d_next) |d_t - d_next|                   if d_next > d_threshold,
        (dtheta_t - dtheta_next) |dtheta_t - dtheta_next|  otherwise.
    """
    xp = jnp if any(isinstance(a, jnp.ndarray) for a in (d_t, d_next, dtheta_t, dtheta_next)) else np
    distance_gain = xp.asarray(d_t) - xp.asarray(d_next)
    angle_gain = xp.asarray(dtheta_t) - xp.asarray(dtheta_next)
    return xp.where(
        xp.asarray(d_next) > d_threshold,
        distance_gain * xp.abs(distance_gain),
        angle_gain * xp.abs(angle_gain),
    )


def ring_sides(ring: RingDimensions) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints (mm) and outward unit normals of the ring's walls, in the ring's frame.

    Returns:
        midpoints: (num_sides, 2) wall-centreline midpoints in mm.
        normals: (num_sides, 2) outward unit normals.
    """
    angles = 2.0 * np.pi * np.arange(ring.num_sides) / ring.num_sides
    normals = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return ring.apothem * normals, normals


def grasp_errors(tip_xy_mm, jaw_axis_xy, ring_xy_mm, ring_rot_xy, side_midpoints_mm, side_normals):
    """Distance d (mm) and angle error (degrees) of the tool tip to the ring's grasp point.

    The grasp point is the midpoint of the wall whose midpoint is closest to the tip (so d is
    the smallest horizontal distance from the tip to a wall midpoint, a continuous function).
    The angle error is the angle between the jaws' opening axis and that wall's outward
    normal, modulo 180 degrees (the jaws are symmetric), in [0, 90].

    Args:
        tip_xy_mm: (2,) horizontal position of the tool tip in mm.
        jaw_axis_xy: (2,) horizontal component of the jaws' opening axis (any length > 0).
        ring_xy_mm: (2,) horizontal position of the ring's centre in mm.
        ring_rot_xy: (2, 2) the ring's rotation restricted to the horizontal plane.
        side_midpoints_mm: (num_sides, 2) wall midpoints in the ring's frame, mm.
        side_normals: (num_sides, 2) wall normals in the ring's frame.

    Returns:
        (d_mm, angle_error_deg, side_index).
    """
    midpoints = ring_xy_mm + side_midpoints_mm @ ring_rot_xy.T  # (num_sides, 2)
    normals = side_normals @ ring_rot_xy.T  # (num_sides, 2)
    distances = jnp.linalg.norm(midpoints - tip_xy_mm, axis=-1)
    side = jnp.argmin(distances)
    normal = normals[side]
    jaw_angle = jnp.arctan2(jaw_axis_xy[1], jaw_axis_xy[0])
    normal_angle = jnp.arctan2(normal[1], normal[0])
    delta = jnp.mod(jaw_angle - normal_angle, jnp.pi)  # in [0, pi)
    angle_error = jnp.degrees(jnp.minimum(delta, jnp.pi - delta))
    return distances[side], angle_error, side


def grasp_offset(tip_xy_mm, jaw_axis_xy, ring_xy_mm, ring_rot_xy, side_midpoints_mm, side_normals):
    """Where the grasp point is from the tool tip, and which way the jaws must turn.

    The same wall as `grasp_errors` (the one whose midpoint is closest to the tip), with the
    same arguments. Returns (tip - grasp point in mm, (2,); the signed angle from the wall's
    outward normal to the jaws' opening axis, modulo 180, in degrees in [-90, 90); the wall's
    index): the norm of the first is d, the absolute value of the second the angle error.
    """
    midpoints = ring_xy_mm + side_midpoints_mm @ ring_rot_xy.T
    normals = side_normals @ ring_rot_xy.T
    side = jnp.argmin(jnp.linalg.norm(midpoints - tip_xy_mm, axis=-1))
    normal = normals[side]
    delta = jnp.arctan2(jaw_axis_xy[1], jaw_axis_xy[0]) - jnp.arctan2(normal[1], normal[0])
    signed = jnp.mod(delta + jnp.pi / 2, jnp.pi) - jnp.pi / 2
    return tip_xy_mm - midpoints[side], jnp.degrees(signed), side
