"""A scripted peg transfer for MuJoCo (C): grasp a wall of the ring, lift, carry, place, release.

The controller drives the scene's position actuators with setpoints that follow minimum-jerk
interpolation between waypoints, at speeds a surgeon's instrument tip reaches. It works on a
plain `mujoco.MjModel` / `mujoco.MjData` pair and keeps no global state: `SceneGeometry`
holds what it reads once from the model (ids, sizes), the planning functions are pure
functions of the ring's pose, and `follow` is the one place that steps the physics.

The sequence of `transfer`:

1. pick a wall of the ring (its midpoint and outward normal are the wall geom's local
   position and local x axis in the ring body's frame);
2. move the tip above the wall's midpoint, rolling so the jaws' opening axis (the tip site's
   x axis) is parallel to the wall's normal (mod 180 degrees), and open the jaws wide;
3. descend until the jaws straddle the wall, close them past parallel so they squeeze;
4. lift the ring until its bottom clears the peg tops;
5. carry it so its centre is above the destination peg (the ring's offset from the tip is
   measured after the lift, and corrected once above the peg);
6. lower it over the peg, open the jaws, and retract upwards.

`ring_on_peg` is the success test: the peg passes through the ring's hole and the ring rests
low on the board. Positions in this module's API are in metres (MJCF units), angles in
radians; the configuration is in millimetres, degrees and seconds like the rest of the project.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_peg.dimensions import MM
from mjx_peg.geometry import SceneGeometry


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TransferConfig:
    """How the scripted transfer moves: speeds, heights, jaw angles, waiting times."""

    speed_mm_s: float = 60.0
    """Mean speed of the tip along a move (a minimum-jerk move peaks at 1.875 times it)."""
    vertical_speed_mm_s: float = 40.0
    """Mean speed of the tip for moves that are mostly vertical (descents, lifts)."""
    roll_speed_deg_s: float = 180.0
    """Mean roll speed of the instrument."""
    jaw_speed_deg_s: float = 300.0
    """Mean speed of each jaw about its hinge."""
    min_move_s: float = 0.1
    """Shortest duration of any move."""
    approach_height_mm: float = 8.0
    """Height of the jaws' tips above the ring's top while moving over it."""
    grasp_depth_mm: float = 5.0
    """How far below the wall's top edge the jaws' tips reach when grasping."""
    jaw_open_deg: float = 30.0
    """Opening of each jaw for the approach and the release."""
    jaw_close_deg: float = -12.0
    """Jaw setpoint when grasping: past parallel, so the jaws squeeze the wall."""
    grasp_jitter_mm: float = 1.5
    """Random offset of the grasp point along the wall, at most this either way."""
    lift_clearance_mm: float = 8.0
    """Height of the ring's bottom above the peg tops while it is carried."""
    release_height_mm: float = 1.5
    """Height of the ring's bottom above the board when the jaws open."""
    retract_height_mm: float = 40.0
    """Tip height above the table after the release."""
    dwell_s: float = 0.1
    """Pause after arriving above a target, after closing and after opening the jaws."""
    settle_s: float = 0.3
    """Time given to the ring to come to rest at the end."""
    wall_choice: str = "random"
    """Which wall to grasp: "random" (drawn with the rng) or "nearest" (to the tip)."""

    def __post_init__(self):
        for name in ("speed_mm_s", "vertical_speed_mm_s", "roll_speed_deg_s", "jaw_speed_deg_s", "min_move_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be positive")
        for name in ("approach_height_mm", "lift_clearance_mm", "release_height_mm", "dwell_s", "settle_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be non-negative")
        if self.grasp_depth_mm <= 0:
            raise ValueError("grasp_depth_mm: must be positive")
        if self.grasp_jitter_mm < 0:
            raise ValueError("grasp_jitter_mm: must be non-negative")
        if self.jaw_close_deg >= self.jaw_open_deg:
            raise ValueError("jaw_close_deg: must be below jaw_open_deg")
        if self.wall_choice not in ("random", "nearest"):
            raise ValueError(f"wall_choice: {self.wall_choice!r}; choose 'random' or 'nearest'")


# --------------------------------------------------------------------------------------
# Waypoints and their minimum-jerk interpolation
# --------------------------------------------------------------------------------------
class Waypoint(NamedTuple):
    """A setpoint of the instrument, reached `duration` seconds after the previous one."""

    pose: np.ndarray
    """(4,) tip x, y, z (m) and roll (rad); the wrist stays straight."""
    jaw: float
    """Setpoint of both jaws (rad)."""
    duration: float
    """Seconds to reach this waypoint from the previous one."""


def _min_jerk(s: float) -> float:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


class Trajectory:
    """Setpoints along a list of waypoints, minimum-jerk between consecutive ones."""

    def __init__(self, start_pose: np.ndarray, start_jaw: float, waypoints: Sequence[Waypoint]):
        self.points = [(np.asarray(start_pose, float), float(start_jaw))]
        self.points += [(np.asarray(w.pose, float), float(w.jaw)) for w in waypoints]
        self.times = np.concatenate([[0.0], np.cumsum([w.duration for w in waypoints])])

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def __call__(self, t: float) -> tuple[np.ndarray, float]:
        """(pose, jaw) at time `t` seconds; the last waypoint after the end."""
        k = int(np.searchsorted(self.times, t, side="right"))
        if k >= len(self.times):
            return self.points[-1]
        (pose0, jaw0), (pose1, jaw1) = self.points[k - 1], self.points[k]
        span = self.times[k] - self.times[k - 1]
        s = _min_jerk((t - self.times[k - 1]) / span) if span > 0 else 1.0
        return pose0 + s * (pose1 - pose0), jaw0 + s * (jaw1 - jaw0)


def move_duration(config: TransferConfig, start: tuple[np.ndarray, float], pose: np.ndarray, jaw: float) -> float:
    """Seconds for a move from `start` (pose, jaw) to (`pose`, `jaw`) at the config's speeds."""
    delta = np.asarray(pose, float) - np.asarray(start[0], float)
    horizontal, vertical = np.linalg.norm(delta[:2]), abs(delta[2])
    translation = horizontal / (config.speed_mm_s * MM) + vertical / (config.vertical_speed_mm_s * MM)
    roll = abs(delta[3]) / math.radians(config.roll_speed_deg_s)
    jaws = abs(jaw - float(start[1])) / math.radians(config.jaw_speed_deg_s)
    return max(config.min_move_s, translation, roll, jaws)


def _path(config: TransferConfig, start: tuple[np.ndarray, float], targets) -> list[Waypoint]:
    """Timed waypoints through `targets`, each (pose, jaw) or (pose, jaw, dwell seconds).

    A target equal to the previous one adds no move, only its dwell.
    """
    waypoints, previous = [], (np.asarray(start[0], float), float(start[1]))
    for target in targets:
        pose, jaw = np.asarray(target[0], float), float(target[1])
        if not (np.allclose(pose, previous[0], rtol=0.0, atol=1e-9) and abs(jaw - previous[1]) < 1e-9):
            waypoints.append(Waypoint(pose, jaw, move_duration(config, previous, pose, jaw)))
        if len(target) > 2 and target[2] > 0:
            waypoints.append(Waypoint(pose, jaw, float(target[2])))
        previous = (pose, jaw)
    return waypoints


# --------------------------------------------------------------------------------------
# Reading and writing the scene's state
# --------------------------------------------------------------------------------------
def ring_pose(geometry: SceneGeometry, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """The ring's centre (3,) and rotation matrix (3, 3) in the world."""
    body = geometry.ring_body
    return data.xpos[body].copy(), data.xmat[body].reshape(3, 3).copy()


def tool_setpoint(geometry: SceneGeometry, data: mujoco.MjData) -> tuple[np.ndarray, float]:
    """The current actuator setpoints as (pose (4,), jaw): where a new trajectory starts."""
    ctrl = data.ctrl[geometry.actuators]
    return ctrl[:4].copy(), float(0.5 * (ctrl[6] + ctrl[7]))


def apply_setpoint(geometry: SceneGeometry, data: mujoco.MjData, pose: np.ndarray, jaw: float) -> None:
    """Writes a tip pose (x, y, z, roll) and a jaw angle to the actuators (wrist straight)."""
    data.ctrl[geometry.actuators] = [pose[0], pose[1], pose[2], pose[3], 0.0, 0.0, jaw, jaw]


def place_ring(model: mujoco.MjModel, data: mujoco.MjData, xy: Sequence[float], yaw: float) -> None:
    """Puts the ring at rest on the board, centred at `xy` (m), turned by `yaw` (rad)."""
    geometry = SceneGeometry.from_model(model)
    z = geometry.board_top + 0.5 * geometry.wall_height
    adr = geometry.ring_qpos
    data.qpos[adr : adr + 7] = [xy[0], xy[1], z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    data.qvel[geometry.ring_dof : geometry.ring_dof + 6] = 0.0
    mujoco.mj_forward(model, data)


def place_tool(model: mujoco.MjModel, data: mujoco.MjData, position: Sequence[float], roll: float, jaw: float) -> None:
    """Puts the instrument with its tip at `position` (m) and holds it there; zeroes all velocities."""
    geometry = SceneGeometry.from_model(model)
    pose = np.array([*position, roll], float)
    data.qpos[geometry.tool_qpos] = [*pose, 0.0, 0.0]
    data.qpos[geometry.jaw_qpos] = jaw
    data.qvel[:] = 0.0
    apply_setpoint(geometry, data, pose, jaw)
    mujoco.mj_forward(model, data)


# --------------------------------------------------------------------------------------
# Planning: the waypoints are pure functions of the ring's pose and the current setpoint
# --------------------------------------------------------------------------------------
def wall_grasp_points(
    geometry: SceneGeometry, ring_pos: np.ndarray, ring_mat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World midpoints (num_sides, 3) and horizontal unit normals (num_sides, 2) of the walls."""
    midpoints = ring_pos + geometry.wall_midpoints @ ring_mat.T
    normals = (geometry.wall_normals @ ring_mat.T)[:, :2]
    return midpoints, normals / np.linalg.norm(normals, axis=-1, keepdims=True)


def roll_for_normal(normal_xy: np.ndarray, current_roll: float, roll_range: tuple[float, float]) -> float:
    """The roll that makes the opening axis parallel to `normal_xy` (mod pi), nearest `current_roll`.

    At roll r the opening axis (the tip site's x axis) is (cos r, sin r). Of the equivalent
    angles (the jaws are symmetric, so every pi) the one closest to the current roll inside
    the joint range is returned.
    """
    angle = math.atan2(normal_xy[1], normal_xy[0])
    lo, hi = roll_range
    candidates = [angle + k * math.pi for k in range(-3, 4)]
    inside = [a for a in candidates if lo <= a <= hi] or [min(max(angle, lo), hi)]
    return min(inside, key=lambda a: abs(a - current_roll))


def choose_wall(geometry: SceneGeometry, data: mujoco.MjData, config: TransferConfig, rng: np.random.Generator) -> int:
    """The wall to grasp: drawn uniformly, or the one whose midpoint is nearest the tip."""
    if config.wall_choice == "random":
        return int(rng.integers(len(geometry.wall_midpoints)))
    midpoints, _ = wall_grasp_points(geometry, *ring_pose(geometry, data))
    tip = data.qpos[geometry.tool_qpos[:2]]
    return int(np.argmin(np.linalg.norm(midpoints[:, :2] - tip, axis=-1)))


def plan_grasp(
    geometry: SceneGeometry,
    config: TransferConfig,
    start: tuple[np.ndarray, float],
    ring_pos: np.ndarray,
    ring_mat: np.ndarray,
    wall: int,
    along_mm: float = 0.0,
) -> tuple[list[Waypoint], float]:
    """Waypoints that grasp `wall` and lift the ring clear of the pegs.

    Args:
        geometry: the scene's geometry.
        config: speeds and heights.
        start: the current setpoint (pose (4,), jaw).
        ring_pos, ring_mat: the ring's pose.
        wall: index of the wall to grasp.
        along_mm: offset of the grasp point along the wall from its midpoint.

    Returns:
        (waypoints, drop): `drop` is how far the ring's bottom hangs below the tip once held.
    """
    midpoints, normals = wall_grasp_points(geometry, ring_pos, ring_mat)
    normal = normals[wall]
    along = np.array([-normal[1], normal[0]])
    grasp_xy = midpoints[wall, :2] + along_mm * MM * along
    roll = roll_for_normal(normal, float(start[0][3]), geometry.roll_range)
    wall_top = midpoints[wall, 2] + 0.5 * geometry.wall_height
    above_z = wall_top + config.approach_height_mm * MM + geometry.jaw_reach
    grasp_z = wall_top - config.grasp_depth_mm * MM + geometry.jaw_reach
    drop = grasp_z - (wall_top - geometry.wall_height)
    carry_z = geometry.peg_top + config.lift_clearance_mm * MM + drop
    start_pose = np.asarray(start[0], float)
    safe_z = max(above_z, float(start_pose[2]))  # never descend while travelling
    open_, close = math.radians(config.jaw_open_deg), math.radians(config.jaw_close_deg)
    targets = [
        (np.array([*start_pose[:2], safe_z, start_pose[3]]), start[1]),
        (np.array([*grasp_xy, safe_z, roll]), open_),
        (np.array([*grasp_xy, above_z, roll]), open_, config.dwell_s),
        (np.array([*grasp_xy, grasp_z, roll]), open_, config.dwell_s),
        (np.array([*grasp_xy, grasp_z, roll]), close, config.dwell_s),
        (np.array([*grasp_xy, carry_z, roll]), close, config.dwell_s),
    ]
    return _path(config, start, targets), drop


def plan_carry(
    geometry: SceneGeometry,
    config: TransferConfig,
    start: tuple[np.ndarray, float],
    ring_offset_xy: np.ndarray,
    destination_xy: np.ndarray,
    drop: float,
) -> list[Waypoint]:
    """Waypoints that carry a held ring, clear of the pegs, until its centre is above `destination_xy`.

    Args:
        geometry: the scene's geometry.
        config: speeds and heights.
        start: the current setpoint (pose (4,), jaw).
        ring_offset_xy: the ring's centre minus the tip, horizontally, as it is held.
        destination_xy: the destination peg's centre.
        drop: how far the ring's bottom hangs below the tip.
    """
    start_pose = np.asarray(start[0], float)
    tip_xy = np.asarray(destination_xy, float) - ring_offset_xy
    carry_z = max(float(start_pose[2]), geometry.peg_top + config.lift_clearance_mm * MM + drop)
    return _path(config, start, [(np.array([*tip_xy, carry_z, start_pose[3]]), start[1], config.dwell_s)])


def plan_release(
    geometry: SceneGeometry,
    config: TransferConfig,
    start: tuple[np.ndarray, float],
    ring_offset_xy: np.ndarray,
    destination_xy: np.ndarray,
    drop: float,
) -> list[Waypoint]:
    """Waypoints that lower a held ring over `destination_xy`, open the jaws and retract upwards.

    The arguments are those of `plan_carry`.
    """
    start_pose = np.asarray(start[0], float)
    tip_xy = np.asarray(destination_xy, float) - ring_offset_xy
    release_z = geometry.board_top + config.release_height_mm * MM + drop
    retract_z = max(config.retract_height_mm * MM, float(start_pose[2]))
    roll, close, open_ = start_pose[3], start[1], math.radians(config.jaw_open_deg)
    targets = [
        (np.array([*tip_xy, release_z, roll]), close, config.dwell_s),
        (np.array([*tip_xy, release_z, roll]), open_, config.dwell_s),
        (np.array([*tip_xy, retract_z, roll]), open_),
    ]
    return _path(config, start, targets)


# --------------------------------------------------------------------------------------
# Execution: the one place that steps the physics
# --------------------------------------------------------------------------------------
def follow(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geometry: SceneGeometry,
    waypoints: Sequence[Waypoint],
    on_step: Callable[[mujoco.MjData], None] | None = None,
) -> None:
    """Steps the physics while the actuators follow `waypoints` from the current setpoint."""
    trajectory = Trajectory(*tool_setpoint(geometry, data), waypoints)
    steps = math.ceil(trajectory.duration / model.opt.timestep)
    for k in range(1, steps + 1):
        apply_setpoint(geometry, data, *trajectory(k * model.opt.timestep))
        mujoco.mj_step(model, data)
        if on_step is not None:
            on_step(data)


def hold(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    seconds: float,
    on_step: Callable[[mujoco.MjData], None] | None = None,
) -> None:
    """Steps the physics for `seconds` with the setpoints unchanged."""
    for _ in range(math.ceil(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
        if on_step is not None:
            on_step(data)


def ring_lifted(geometry: SceneGeometry, data: mujoco.MjData) -> bool:
    """Whether the ring's lowest corner is above the peg tops (it is free of every peg)."""
    pos, mat = ring_pose(geometry, data)
    return bool(np.min(pos[2] + geometry.ring_corners @ mat[2]) > geometry.peg_top)


def ring_on_peg(
    model: mujoco.MjModel, data: mujoco.MjData, peg_xy: Sequence[float], geometry: SceneGeometry | None = None
) -> bool:
    """Whether the ring sits on the peg at `peg_xy` (m): the peg passes through its hole.

    True when the peg's centre lies inside the hole shrunk by the peg's radius (on the inner
    side of every wall's inner face, by at least the radius: so the peg fits through) and
    the ring is low: its centre at most half a wall height above where it rests on the board,
    which puts its walls well below the peg's top. `geometry`: the model's, if already read.
    """
    geometry = geometry if geometry is not None else SceneGeometry.from_model(model)
    pos, mat = ring_pose(geometry, data)
    offset = np.array([peg_xy[0] - pos[0], peg_xy[1] - pos[1], 0.0])
    normals = geometry.wall_normals @ mat.T  # world
    horizontal = normals[:, :2] / np.linalg.norm(normals[:, :2], axis=-1, keepdims=True)
    inside = np.all(horizontal @ offset[:2] <= geometry.hole_inradius - geometry.peg_radius)
    low = pos[2] <= geometry.board_top + geometry.wall_height
    return bool(inside and low)


def held_offset(geometry: SceneGeometry, data: mujoco.MjData) -> np.ndarray:
    """The ring's centre minus the tip, horizontally (2,): where the held ring hangs."""
    return ring_pose(geometry, data)[0][:2] - data.site_xpos[geometry.tip_site][:2]


def transfer(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    destination_peg_xy: Sequence[float],
    rng: np.random.Generator,
    config: TransferConfig = TransferConfig(),
    on_step: Callable[[mujoco.MjData], None] | None = None,
) -> bool:
    """Grasps the ring, carries it onto the peg at `destination_peg_xy` (m) and releases it.

    The instrument starts from its current actuator setpoints. `rng` draws the wall (with
    `wall_choice="random"`) and the grasp point's offset along it. `on_step` is called after
    every physics step (for a viewer, a recorder or a log).

    Returns:
        Whether the ring ends on the destination peg (`ring_on_peg`). False early, with the
        instrument left holding its last setpoint, if the ring was not lifted clear of the pegs.
    """
    geometry = SceneGeometry.from_model(model)
    destination = np.asarray(destination_peg_xy, float)
    wall = choose_wall(geometry, data, config, rng)
    along_mm = rng.uniform(-config.grasp_jitter_mm, config.grasp_jitter_mm)
    start = tool_setpoint(geometry, data)
    grasp, drop = plan_grasp(geometry, config, start, *ring_pose(geometry, data), wall, along_mm)
    follow(model, data, geometry, grasp, on_step)
    if not ring_lifted(geometry, data):
        return False
    # Carry twice: to where the destination is for the ring as it hangs after the lift, then a
    # correction for where it hangs on arrival (the grasp may give a little while moving).
    for _ in range(2):
        carry = plan_carry(
            geometry, config, tool_setpoint(geometry, data), held_offset(geometry, data), destination, drop
        )
        follow(model, data, geometry, carry, on_step)
    release = plan_release(
        geometry, config, tool_setpoint(geometry, data), held_offset(geometry, data), destination, drop
    )
    follow(model, data, geometry, release, on_step)
    hold(model, data, config.settle_s, on_step)
    return ring_on_peg(model, data, destination)
