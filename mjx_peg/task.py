"""The coarse-control task: the action table, the grasp geometry, the paper's reward, and
`PegTask`, the MDP's pure functions on one scene and config.

Everything here is a pure function of arrays, so the MJX environment, the MuJoCo (C)
environment, the interactive runtime and the tests share one definition.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_peg.config import EnvConfig
from mjx_peg.dimensions import MM, RingDimensions, scene_dimensions
from mjx_peg.geometry import SceneGeometry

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


def _array_module(*values):
    """jax.numpy if any value is a JAX array or tracer, else numpy (exact float64 arithmetic)."""
    return jnp if any(isinstance(v, jax.Array | jax.core.Tracer) for v in values) else np


_PIXEL_WORDS = {2: jnp.uint16, 4: jnp.uint32}
"""Frame stacks whose bytes of one pixel make one unsigned word, by stack size."""


def _push_frame_in_words(obs, frame, fresh):
    """`PegTask.push_frame` on a JAX stack of 2 or 4 frames, each pixel's stack as one word.

    Shifting a stack along its last axis of 2 or 4 bytes runs on a GPU at a fraction of the
    memory bandwidth (one byte per lane). Seen as one little-endian word per pixel (the oldest
    frame in the lowest byte), the shift is a word shifted right by a byte with the new frame
    in the top byte: one read and one write of the stack, the same bytes.
    """
    word = _PIXEL_WORDS[obs.shape[-1]]
    top = 8 * (obs.shape[-1] - 1)
    stacks = jax.lax.bitcast_convert_type(obs, word)
    new = frame.astype(word)
    pushed = (stacks >> 8) | (new << top)
    repeated = new * word(sum(1 << (8 * i) for i in range(obs.shape[-1])))
    return jax.lax.bitcast_convert_type(jnp.where(fresh, repeated, pushed), jnp.uint8)


def _next_setpoint(setpoint, action, steps, low, high):
    """The setpoint plus the action's step, clamped; out-of-range action indices are clipped."""
    xp = _array_module(setpoint, action)
    step = xp.asarray(steps)[xp.clip(action, 0, len(steps) - 1)]
    return xp.clip(setpoint + step, low, high)


@dataclasses.dataclass(frozen=True, eq=False)
class PegTask:
    """The coarse-control MDP written once: every runner (the MJX env, the MuJoCo (C) env,
    the interactive runtime's autopilot) calls these pure functions.

    Built from a scene model and an `EnvConfig` (`PegTask.from_model`); holds only static
    arrays. Setpoints are (x m, y m, roll rad), as the actuators take them; distances in the
    measurements are mm and angles degrees, as the paper writes them. Functions that take a
    setpoint work on numpy (float64, exact) and JAX arrays alike; the others are JAX.
    """

    config: EnvConfig
    geometry: SceneGeometry
    actions: np.ndarray
    """(num_actions, 3) `[dx_mm, dy_mm, droll_deg]` per action index (`action_table`)."""
    action_steps: np.ndarray
    """(num_actions, 3) float32 setpoint steps in metres and radians."""
    setpoint_low: np.ndarray
    """(3,) float32 lowest setpoint: the workspace's corner and the roll joint's lower limit."""
    setpoint_high: np.ndarray
    """(3,) float32 highest setpoint."""
    setpoint_low_mm_deg: np.ndarray
    """(3,) float64 `setpoint_low` in mm and degrees, exactly as the layout and the joint have it."""
    setpoint_high_mm_deg: np.ndarray
    """(3,) float64 `setpoint_high` in mm and degrees."""
    tip_height_mm: float
    """The fixed height of the tool tip during coarse control (mm)."""
    jaw_open_deg: float
    """The jaws' opening during coarse control (degrees)."""
    ring_z: float
    """Height of the ring's centre resting on the board (m)."""
    positions_xy: np.ndarray
    """(num_positions, 2) centres (m) of the pegs that are positions 1, 2, ... (float64, as
    the model has them; JAX functions see them as float32)."""
    start_region: tuple[float, float, float, float]
    """Where the tool tip starts (x0, y0, x1, y1) in mm: the layout's region A."""
    side_midpoints_mm: np.ndarray
    """(num_sides, 2) float32 wall midpoints in the ring's frame (mm)."""
    side_normals: np.ndarray
    """(num_sides, 2) float32 outward unit wall normals in the ring's frame."""
    qpos0: np.ndarray
    """(nq,) the model's reference joint positions."""
    num_actuators: int

    @classmethod
    def from_model(cls, model: mujoco.MjModel, config: EnvConfig) -> PegTask:
        """The task on a scene built by `mjx_peg.scene` (or one with its names)."""
        geometry = SceneGeometry.from_model(model)
        dims = scene_dimensions(config.layout)
        layout = dims.layout
        pegs = config.position_pegs if config.position_pegs is not None else layout.positions
        normals = geometry.wall_normals[:, :2]
        actions = action_table(config.dx_mm, config.dy_mm, config.droll_deg)
        (x0, y0, x1, y1) = layout.workspace
        roll_lo, roll_hi = geometry.roll_range
        return cls(
            config=config,
            geometry=geometry,
            actions=actions,
            action_steps=actions * np.array([MM, MM, np.pi / 180.0], dtype=np.float32),
            setpoint_low=np.array([x0 * MM, y0 * MM, roll_lo], dtype=np.float32),
            setpoint_high=np.array([x1 * MM, y1 * MM, roll_hi], dtype=np.float32),
            setpoint_low_mm_deg=np.array([x0, y0, np.degrees(roll_lo)]),
            setpoint_high_mm_deg=np.array([x1, y1, np.degrees(roll_hi)]),
            tip_height_mm=layout.tip_height,
            jaw_open_deg=dims.instrument.jaw_open_deg,
            ring_z=geometry.board_top + 0.5 * geometry.wall_height,
            positions_xy=np.array([model.geom(f"peg_{index}").pos[:2] for index in pegs]),
            start_region=layout.region_a,
            side_midpoints_mm=(geometry.wall_midpoints[:, :2] / MM).astype(np.float32),
            side_normals=(normals / np.linalg.norm(normals, axis=-1, keepdims=True)).astype(np.float32),
            qpos0=np.asarray(model.qpos0).copy(),
            num_actuators=int(model.nu),
        )

    @property
    def tip_height(self) -> float:
        """The fixed tip height in metres."""
        return self.tip_height_mm * MM

    @property
    def jaw_open(self) -> float:
        """The coarse-control jaw opening in radians."""
        return float(np.radians(self.jaw_open_deg))

    @property
    def num_actions(self) -> int:
        """Size of the discrete action set."""
        return len(self.actions)

    @property
    def observation_shape(self) -> tuple[int, int, int]:
        """(image_size, image_size, frame_stack) of the uint8 observations."""
        return self.config.observation_shape

    # ----------------------------------------------------------------------------------
    # Starts and actions
    # ----------------------------------------------------------------------------------
    def sample_start(self, rng: jax.Array):
        """A random start (qpos, setpoint, position): the target on one of the config's start
        positions at a uniform yaw, the tip uniform in region A, the roll uniform in +-90 deg."""
        k_pos, k_yaw, k_tip, k_roll = jax.random.split(rng, 4)
        position = jax.random.choice(k_pos, jnp.asarray(self.config.start_positions, jnp.int32))
        ring_xy = jnp.asarray(self.positions_xy, jnp.float32)[position - 1]
        yaw = jax.random.uniform(k_yaw, (), minval=0.0, maxval=2.0 * jnp.pi)
        x0, y0, x1, y1 = self.start_region
        tip_xy = jax.random.uniform(k_tip, (2,), minval=jnp.array([x0, y0]) * MM, maxval=jnp.array([x1, y1]) * MM)
        roll = jax.random.uniform(k_roll, (), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
        g = self.geometry
        qpos = jnp.asarray(self.qpos0, dtype=jnp.float32)
        yaw_quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)])
        ring = jnp.concatenate([jnp.array([ring_xy[0], ring_xy[1], self.ring_z]), yaw_quat])
        qpos = qpos.at[g.ring_qpos : g.ring_qpos + 7].set(ring)
        qpos = qpos.at[g.tool_qpos].set(self.tool_qpos(jnp.stack([tip_xy[0], tip_xy[1], roll])))
        qpos = qpos.at[g.jaw_qpos].set(self.jaw_open)
        return qpos, jnp.stack([tip_xy[0], tip_xy[1], roll]), position.astype(jnp.int32)

    def clamp_setpoint(self, setpoint):
        """A setpoint (x m, y m, roll rad) clamped to the workspace and the roll range."""
        xp = _array_module(setpoint)
        return xp.clip(setpoint, self.setpoint_low, self.setpoint_high)

    def next_setpoint(self, setpoint, action):
        """The setpoint after one action index, clamped (out-of-range indices are clipped)."""
        return _next_setpoint(setpoint, action, self.action_steps, self.setpoint_low, self.setpoint_high)

    def next_setpoint_mm_deg(self, setpoint, action):
        """`next_setpoint` on a float64 setpoint in mm and degrees (x mm, y mm, roll deg), the
        interactive runtime's units: the same rule on the exact action table and bounds."""
        actions = self.actions.astype(np.float64)
        return _next_setpoint(setpoint, action, actions, self.setpoint_low_mm_deg, self.setpoint_high_mm_deg)

    def clamp_setpoint_mm_deg(self, setpoint):
        """`clamp_setpoint` on a setpoint in mm and degrees."""
        return np.clip(setpoint, self.setpoint_low_mm_deg, self.setpoint_high_mm_deg)

    def tool_qpos(self, setpoint):
        """The tool joints' positions (x, y, z, roll, pitch, yaw) that put the tip at a setpoint."""
        xp = _array_module(setpoint)
        return xp.stack([setpoint[0], setpoint[1], xp.asarray(self.tip_height), setpoint[2], 0.0, 0.0])

    def ctrl_for(self, setpoint, jaw=None):
        """Actuator targets (nu,) for a setpoint at the fixed height, jaws at `jaw` (rad;
        default the coarse-control opening)."""
        jaw = self.jaw_open if jaw is None else jaw
        targets = jnp.stack([setpoint[0], setpoint[1], jnp.asarray(self.tip_height), setpoint[2], 0.0, 0.0, jaw, jaw])
        return jnp.zeros(self.num_actuators).at[self.geometry.actuators].set(targets)

    # ----------------------------------------------------------------------------------
    # Measurements, reward, frames
    # ----------------------------------------------------------------------------------
    def grasp_inputs(self, site_xpos, site_xmat, ring_xpos, ring_xmat):
        """The arguments of `grasp_errors`/`grasp_offset` from the tip site's and the ring's
        world poses (metres; each `xmat` (3, 3) or (9,))."""
        site_xmat = jnp.reshape(site_xmat, (3, 3))
        ring_xmat = jnp.reshape(ring_xmat, (3, 3))
        return (
            jnp.asarray(site_xpos)[:2] / MM,
            site_xmat[:2, 0],
            jnp.asarray(ring_xpos)[:2] / MM,
            ring_xmat[:2, :2],
            jnp.asarray(self.side_midpoints_mm),
            jnp.asarray(self.side_normals),
        )

    def poses(self, data):
        """(tip site xpos, tip site xmat, ring xpos, ring xmat) of an mjx.Data or a MjData."""
        g = self.geometry
        return (
            jnp.asarray(data.site_xpos)[g.tip_site],
            jnp.asarray(data.site_xmat).reshape(-1, 3, 3)[g.tip_site],
            jnp.asarray(data.xpos)[g.ring_body],
            jnp.asarray(data.xmat).reshape(-1, 3, 3)[g.ring_body],
        )

    def measure(self, site_xpos, site_xmat, ring_xpos, ring_xmat):
        """d (mm), the angle error (degrees) and the grasped wall's index, from the poses."""
        return grasp_errors(*self.grasp_inputs(site_xpos, site_xmat, ring_xpos, ring_xmat))

    def reward(self, d_t, d_next, angle_t, angle_next):
        """Eq. 1 with the config's d_threshold."""
        return paper_reward(d_t, d_next, angle_t, angle_next, self.config.d_threshold_mm)

    def success(self, d, angle):
        """The goal: d and the angle error within the config's success bounds."""
        return (d <= self.config.success_distance_mm) & (angle <= self.config.success_angle_deg)

    def push_frame(self, obs, frame, fresh):
        """The frame stack after a new frame: shifted with the frame last, or (`fresh`, as a
        reset does) the frame repeated `frame_stack` times. numpy in, numpy out."""
        xp = _array_module(obs, frame, fresh)
        if xp is jnp and obs.shape[-1] in _PIXEL_WORDS:
            return _push_frame_in_words(obs, frame, fresh)
        pushed = xp.concatenate([obs[..., 1:], frame[..., None]], axis=-1)
        return xp.where(fresh, self.first_stack(frame), pushed)

    def first_stack(self, frame):
        """An episode's first frame stack: the frame repeated `frame_stack` times."""
        return _array_module(frame).repeat(frame[..., None], self.config.render.frame_stack, axis=-1)
