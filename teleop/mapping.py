"""The relative, clutched mapping from the handheld controller to the instrument (pure functions).

As dVRK's teleoperation does it: on engage, record the controller's pose and the
instrument's commanded pose; then

    p_tool = p_tool0 + scale * (p_hand - p_hand0)
    R_tool = (R_hand R_hand0^T) R_tool0

with the controller's pose first rotated into the world frame. The clutch (or anything that
disengages the mapping) holds the instrument; engaging again re-records both poses, so the
command never jumps. The target is clamped to the workspace and the joint ranges, and the
command follows it under speed limits.

The instrument's command is a `ToolCommand`: tip position (mm, world), the joint angles of
roll (about the shaft, world z), wrist pitch (about x) and wrist yaw (about y) in degrees,
and the jaw angle in degrees. The tip frame's rotation is Rz(roll) Rx(pitch) Ry(yaw); its x
axis is the jaws' opening axis.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from teleop.config import MappingConfig
from teleop.rotations import quat_from_matrix, quat_to_matrix


# ---------------------------------------------------------------------------------------
# Poses and rotations
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ToolCommand:
    """A commanded pose of the instrument."""

    position_mm: np.ndarray
    """(3,) tool-tip position in the world, mm."""
    angles_deg: np.ndarray
    """(3,) roll, wrist pitch and wrist yaw, degrees."""
    jaw_deg: float
    """Angle of each jaw about its hinge (positive opens), degrees."""

    def __post_init__(self):
        object.__setattr__(self, "position_mm", np.array(self.position_mm, dtype=np.float64).reshape(3))
        object.__setattr__(self, "angles_deg", np.array(self.angles_deg, dtype=np.float64).reshape(3))
        object.__setattr__(self, "jaw_deg", float(self.jaw_deg))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rotation of the tip frame in the world."""
        return tool_rotation(self.angles_deg)

    def as_dict(self) -> dict:
        """Plain JSON-able data (for the session log)."""
        return {
            "position_mm": [round(float(v), 4) for v in self.position_mm],
            "angles_deg": [round(float(v), 4) for v in self.angles_deg],
            "jaw_deg": round(self.jaw_deg, 4),
        }

    def close_to(self, other: ToolCommand, tol: float = 1e-9) -> bool:
        """Whether every component is within `tol` (mm or degrees) of `other`'s."""
        return bool(
            np.all(np.abs(self.position_mm - other.position_mm) <= tol)
            and np.all(np.abs(self.angles_deg - other.angles_deg) <= tol)
            and abs(self.jaw_deg - other.jaw_deg) <= tol
        )


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tool_rotation(angles_deg) -> np.ndarray:
    """Rotation Rz(roll) Rx(pitch) Ry(yaw) of the tip frame for joint angles in degrees."""
    roll, pitch, yaw = np.radians(np.asarray(angles_deg, float))
    return _rz(roll) @ _rx(pitch) @ _ry(yaw)


def tool_angles(rotation: np.ndarray, near_roll_deg: float = 0.0) -> np.ndarray:
    """Roll, pitch, yaw (degrees) with Rz(roll) Rx(pitch) Ry(yaw) = `rotation`.

    The roll is taken, of the angles equal modulo 360 degrees, nearest `near_roll_deg` (so a
    turn through 180 degrees does not flip sign). Pitch is in [-90, 90].
    """
    r = np.asarray(rotation, float)
    pitch = math.asin(max(-1.0, min(1.0, r[2, 1])))
    roll = math.atan2(-r[0, 1], r[1, 1])
    yaw = math.atan2(-r[2, 0], r[2, 2])
    roll_deg = math.degrees(roll)
    roll_deg += 360.0 * round((near_roll_deg - roll_deg) / 360.0)
    return np.array([roll_deg, math.degrees(pitch), math.degrees(yaw)])


# ---------------------------------------------------------------------------------------
# Limits
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Limits:
    """Where the command may go: the tip's box and the joints' ranges (mm, degrees)."""

    position_low_mm: np.ndarray
    """(3,) lowest x, y, z of the tip."""
    position_high_mm: np.ndarray
    """(3,) highest x, y, z of the tip."""
    angles_low_deg: np.ndarray
    """(3,) lowest roll, pitch, yaw."""
    angles_high_deg: np.ndarray
    """(3,) highest roll, pitch, yaw."""
    jaw_low_deg: float
    """Lowest jaw angle."""
    jaw_high_deg: float
    """Highest jaw angle."""

    def clamp(self, command: ToolCommand) -> ToolCommand:
        """The command clamped into the limits."""
        return ToolCommand(
            np.clip(command.position_mm, self.position_low_mm, self.position_high_mm),
            np.clip(command.angles_deg, self.angles_low_deg, self.angles_high_deg),
            min(max(command.jaw_deg, self.jaw_low_deg), self.jaw_high_deg),
        )


def limits_for(config: MappingConfig, workspace_mm, angle_ranges_deg, jaw_range_deg) -> Limits:
    """Limits from the layout's workspace rectangle (x0, y0, x1, y1), the config's heights and the joints' ranges.

    Args:
        config: the mapping's configuration (its `z_range_mm`).
        workspace_mm: (x_min, y_min, x_max, y_max) of the tip.
        angle_ranges_deg: ((lo, hi) roll, (lo, hi) pitch, (lo, hi) yaw).
        jaw_range_deg: (lo, hi) of the jaws.
    """
    x0, y0, x1, y1 = workspace_mm
    angles = np.asarray(angle_ranges_deg, float)
    return Limits(
        position_low_mm=np.array([x0, y0, config.z_range_mm[0]], float),
        position_high_mm=np.array([x1, y1, config.z_range_mm[1]], float),
        angles_low_deg=angles[:, 0].copy(),
        angles_high_deg=angles[:, 1].copy(),
        jaw_low_deg=float(jaw_range_deg[0]),
        jaw_high_deg=float(jaw_range_deg[1]),
    )


def rate_limit(config: MappingConfig, previous: ToolCommand, target: ToolCommand, dt: float) -> ToolCommand:
    """`target`, or the point towards it from `previous` that the speed limits reach in `dt` seconds.

    The tip moves along a straight line at most `max_speed_mm_s`; each rotation joint and the
    jaws move at most their own limit.
    """
    step = target.position_mm - previous.position_mm
    distance = float(np.linalg.norm(step))
    reach = config.max_speed_mm_s * dt
    position = target.position_mm if distance <= reach else previous.position_mm + step * (reach / distance)
    turn = config.max_angular_speed_deg_s * dt
    angles = previous.angles_deg + np.clip(target.angles_deg - previous.angles_deg, -turn, turn)
    jaw_reach = config.max_jaw_speed_deg_s * dt
    jaw = previous.jaw_deg + min(max(target.jaw_deg - previous.jaw_deg, -jaw_reach), jaw_reach)
    return ToolCommand(position, angles, jaw)


# ---------------------------------------------------------------------------------------
# The mapping
# ---------------------------------------------------------------------------------------
def controller_in_world(config: MappingConfig, position_mm, orientation_wxyz) -> tuple[np.ndarray, np.ndarray | None]:
    """The controller's position (mm) and rotation (or None) in the world frame."""
    frame = quat_to_matrix(config.controller_to_world_wxyz)
    position = frame @ np.asarray(position_mm, float)
    rotation = None if orientation_wxyz is None else frame @ quat_to_matrix(orientation_wxyz)
    return position, rotation


def world_to_controller(config: MappingConfig, position_mm, rotation=None) -> tuple[np.ndarray, np.ndarray | None]:
    """Inverse of `controller_in_world`: world position (mm) and rotation to the controller's frame.

    Returns:
        (position_mm, orientation_wxyz or None).
    """
    frame = quat_to_matrix(config.controller_to_world_wxyz)
    position = frame.T @ np.asarray(position_mm, float)
    return position, None if rotation is None else quat_from_matrix(frame.T @ np.asarray(rotation, float))


def grip_to_jaw(config: MappingConfig, grip: float) -> float:
    """Jaw angle (degrees) for a grip in [0, 1] (0 open, 1 closed)."""
    return config.jaw_open_deg + float(grip) * (config.jaw_closed_deg - config.jaw_open_deg)


def jaw_to_grip(config: MappingConfig, jaw_deg: float) -> float:
    """Grip in [0, 1] that commands `jaw_deg` (clipped)."""
    grip = (config.jaw_open_deg - jaw_deg) / (config.jaw_open_deg - config.jaw_closed_deg)
    return min(max(float(grip), 0.0), 1.0)


@dataclasses.dataclass(frozen=True)
class Anchor:
    """The poses recorded on engage: the controller's (in the world frame) and the instrument's command."""

    hand_position_mm: np.ndarray
    """(3,) controller position in the world frame, mm."""
    hand_rotation: np.ndarray | None
    """(3, 3) controller rotation in the world frame; None if the controller gave none."""
    tool: ToolCommand
    """The instrument's command at engagement."""


def engage(config: MappingConfig, position_mm, orientation_wxyz, tool: ToolCommand) -> Anchor:
    """Records both poses: from now on the instrument moves relative to `tool`."""
    position, rotation = controller_in_world(config, position_mm, orientation_wxyz)
    return Anchor(position, rotation, tool)


def mapped_target(
    config: MappingConfig, limits: Limits, anchor: Anchor, position_mm, orientation_wxyz, grip: float
) -> ToolCommand:
    """The instrument's target for a controller pose, relative to the anchor, clamped to the limits.

    The orientation is mapped if `config.track_orientation` and both the anchor and the
    sample have one; otherwise the anchor's tool orientation is kept. The jaws follow `grip`.
    """
    position, rotation = controller_in_world(config, position_mm, orientation_wxyz)
    tool0 = anchor.tool
    target_position = tool0.position_mm + config.scale * (position - anchor.hand_position_mm)
    if config.track_orientation and rotation is not None and anchor.hand_rotation is not None:
        target_rotation = rotation @ anchor.hand_rotation.T @ tool0.rotation
        angles = tool_angles(target_rotation, near_roll_deg=float(tool0.angles_deg[0]))
    else:
        angles = tool0.angles_deg
    return limits.clamp(ToolCommand(target_position, angles, grip_to_jaw(config, grip)))


@dataclasses.dataclass(frozen=True)
class MappingState:
    """The mapping between ticks: the anchor while engaged, None while disengaged (clutch, other modes)."""

    anchor: Anchor | None = None


def follow(
    config: MappingConfig,
    limits: Limits,
    state: MappingState,
    command: ToolCommand,
    position_mm,
    orientation_wxyz,
    grip: float,
    clutch: bool,
    dt: float,
) -> tuple[MappingState, ToolCommand]:
    """One tick of the manual mapping: the new state and the new command.

    With the clutch pressed the instrument holds (`command` is returned) and the mapping
    disengages; the first tick without it engages (records both poses) and returns `command`
    unchanged in position and orientation, so neither engaging nor releasing the clutch jumps.
    The jaws follow the grip at their speed limit from the first engaged tick.

    Args:
        config, limits: the mapping and its limits.
        state: the mapping's state from the previous tick (a fresh `MappingState()` to engage).
        command: the instrument's current command.
        position_mm, orientation_wxyz, grip, clutch: the controller's sample.
        dt: seconds since the previous tick.
    """
    if clutch:
        return MappingState(None), command
    if state.anchor is None:
        anchor = engage(config, position_mm, orientation_wxyz, command)
        jaw_only = ToolCommand(command.position_mm, command.angles_deg, grip_to_jaw(config, grip))
        return MappingState(anchor), rate_limit(config, command, limits.clamp(jaw_only), dt)
    target = mapped_target(config, limits, state.anchor, position_mm, orientation_wxyz, grip)
    return state, rate_limit(config, command, target, dt)


def inverse_target(config: MappingConfig, anchor: Anchor, tool: ToolCommand) -> tuple[np.ndarray, np.ndarray | None]:
    """The controller pose (its own frame: position mm, quaternion or None) that maps onto `tool`.

    Used by the scripted operator to turn a planned instrument pose into a hand pose; ignores
    the limits (a pose inside them maps back onto itself).
    """
    position = anchor.hand_position_mm + (tool.position_mm - anchor.tool.position_mm) / config.scale
    rotation = None
    if anchor.hand_rotation is not None:
        if config.track_orientation:
            rotation = tool.rotation @ anchor.tool.rotation.T @ anchor.hand_rotation
        else:
            rotation = anchor.hand_rotation
    return world_to_controller(config, position, rotation)
