"""Auxiliary targets for the learner: what the frames show, as numbers the torso learns to read.

An optional second loss (`TrainConfig.aux_weight`) trains a linear head on the Q-network's
hidden layer to predict, from the frame stack, the quantities that decide the coarse task: the
tool tip's offset from the ring's centre, the jaws' roll and the ring's yaw (as angles of their
symmetries: the jaws are symmetric every 180 degrees, the triangle every 120), d and the angle
error, and the tip's offset from the grasp point and the signed angle error (which way to go,
which way to turn). The environment knows them; the policy never sees them, it still acts on pixels alone.
All of them are unchanged by a shift of the whole image, so DrQ's random shift keeps them true.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

AUX_SIZE = 12
"""Number of auxiliary targets per observation."""


def auxiliary_targets(state) -> jax.Array:
    """(..., AUX_SIZE) float32 targets of env states (`mjx_peg.env.State`, batched or not),
    from the measures the env keeps in them (no poses computed here).

    In order: the tip's offset from the ring's centre (2), the jaws' roll (cos and sin of twice
    it) and the ring's yaw (of three times it), d and the angle error, and what the policy must
    do about them: the tip's offset from the grasp point (2) and the signed angle error (cos and
    sin of twice it: the sine's sign says which way to turn).
    """
    ring_xy, yaw = state.ring_pose[..., :2], state.ring_pose[..., 2]
    tip_xy, roll = state.setpoint[..., :2], state.setpoint[..., 2]
    offset = (tip_xy - ring_xy) / 0.03  # metres; about [-2, 2] over the workspace
    to_grasp_mm = state.grasp_offset_mm
    signed = jnp.radians(state.signed_angle_deg)
    return jnp.concatenate(
        [
            offset,
            jnp.stack(
                [
                    jnp.cos(2 * roll),
                    jnp.sin(2 * roll),
                    jnp.cos(3 * yaw),
                    jnp.sin(3 * yaw),
                    state.distance_mm / 30.0,
                    state.angle_error_deg / 90.0,
                ],
                axis=-1,
            ),
            to_grasp_mm / 30.0,
            jnp.stack([jnp.cos(2 * signed), jnp.sin(2 * signed)], axis=-1),
        ],
        axis=-1,
    ).astype(jnp.float32)
