"""Following a planned transfer with the hand: what the simulated operators share.

A simulated operator plans the instrument's moves with `mjx_peg.scripted` (grasp the wall
nearest the tip, lift, carry, a corrective carry, place and release) and moves the hand so that
the mapping engaged at `anchor` commands each planned instrument pose. `PlanFollower` is that
part: the current plan, its clock, the hand's pose and grip, and the order of the moves. The
operators (`teleop.operators.scripted`, `teleop.operators.participant`) differ in how they plan
and time each move and in what they do at the ends, which are `PlanFollower`'s parameters.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_peg import scripted as planner
from mjx_peg.dimensions import MM
from teleop import mapping as mapping_lib
from teleop.config import MappingConfig


def ring_lifted(geometry: planner.SceneGeometry, view) -> bool:
    """The ring's lowest corner is above the peg tops (a view's ring pose, mm)."""
    corners_z = view.ring_mm[2] * MM + geometry.ring_corners @ view.ring_rotation[2]
    return bool(np.min(corners_z) > geometry.peg_top)


def hand_for_pose(mapping: MappingConfig, anchor, pose, jaw: float):
    """The hand position (mm), orientation (wxyz, or None) and grip that command a planned tool
    pose `(x, y, z, roll)` (m, rad) and jaw angle (rad) through the mapping engaged at `anchor`."""
    tool = mapping_lib.ToolCommand(pose[:3] / MM, [math.degrees(pose[3]), 0.0, 0.0], math.degrees(jaw))
    position, quat = mapping_lib.inverse_target(mapping, anchor, tool)
    return position, quat, mapping_lib.jaw_to_grip(mapping, tool.jaw_deg)


def planner_pose(command: mapping_lib.ToolCommand) -> tuple[np.ndarray, float]:
    """A command as the planner's (pose (x, y, z m, roll rad), jaw rad); the wrist is taken as straight."""
    pose = np.array([*(command.position_mm * MM), math.radians(command.angles_deg[0])])
    return pose, math.radians(command.jaw_deg)


class PlanFollower:
    """The hand of a simulated operator following planned instrument moves, and the moves' order.

    An operator subclasses it (with `teleop.devices.base.Device`), plans each move in
    `_start_grasp(view, primary)`, `_start_carry(view, phase)` and `_start_release(view)` (each
    sets `_trajectory`, restarts `_plan_time` and enters its phase; a grasp counts in
    `_attempts`), enters phases with `_set_phase(phase, t_s)`, engages `_anchor`, and calls
    `follow_plan` on every MANUAL tick of a plan's phase. Two ticks after a plan's end (its
    command has then arrived) the next move starts:

    - after "grasp": the carry once the ring is lifted (first the clutched "reposition" with
      `reposition_after_lift`, after which the operator starts the carry itself); else another
      grasp (`primary=False`) while fewer than `max_attempts` were made; else `give_up_phase`;
    - after "carry": "recarry", a correction for how the ring hangs on arrival; then "release";
    - after "release": "done"; or, with `settle_s`, the hand keeps still that long ("settle",
      while the session sees the ring rest on the peg) and then grasps again if attempts remain
      (the ring missed the peg), else `give_up_phase`.

    Args:
        geometry: the scene's static geometry (`mjx_peg.geometry.SceneGeometry.from_model`).
        mapping: the session's mapping config (the hand inverts it).
        max_attempts: grasps tried in a trial before giving up (the first is always made).
        give_up_phase: the phase entered on giving up (the trial then runs into its time limit).
        settle_s: after the release, how long to keep still before grasping again; None: "done".
        reposition_after_lift: after lifting the ring, "reposition" before the carry.
    """

    PLAN_PHASES = ("grasp", "carry", "recarry", "release", "settle")
    """The phases in which the hand follows a plan (`follow_plan`)."""

    def __init__(
        self,
        geometry: planner.SceneGeometry,
        mapping: MappingConfig,
        *,
        max_attempts: int,
        give_up_phase: str = "done",
        settle_s: float | None = None,
        reposition_after_lift: bool = False,
    ):
        if settle_s is not None and settle_s <= 0:
            raise ValueError("settle_s: must be positive (or None)")
        self.geometry = geometry
        self.mapping = mapping
        self.max_attempts = int(max_attempts)
        self.give_up_phase = give_up_phase
        self.settle_s = settle_s
        self.reposition_after_lift = bool(reposition_after_lift)
        self.phase = "idle"
        self._position = np.zeros(3)
        self._quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._grip = 0.0
        self._reset_plan()

    def _reset_plan(self) -> None:
        """A new trial: no anchor, no plan, no grasp made."""
        self._anchor: mapping_lib.Anchor | None = None
        self._trajectory: planner.Trajectory | None = None
        self._plan_time = 0.0
        self._attempts = 0
        self._drop = 0.0

    # The operator's own planning (each starts a plan and enters its phase).
    def _start_grasp(self, view, primary: bool) -> None:
        raise NotImplementedError

    def _start_carry(self, view, phase: str) -> None:
        raise NotImplementedError

    def _start_release(self, view) -> None:
        raise NotImplementedError

    def _set_phase(self, phase: str, t_s: float) -> None:
        raise NotImplementedError

    def follow_plan(self, view, dt: float) -> None:
        """Moves the hand `dt` seconds along the current plan; at its end, starts the next move."""
        self._plan_time += dt
        pose, jaw = self._trajectory(self._plan_time)
        position, quat, self._grip = hand_for_pose(self.mapping, self._anchor, pose, jaw)
        self._position = position
        if quat is not None:
            self._quat = quat
        # Two ticks after the plan's end the command has arrived: take the next step.
        if self._plan_time < self._trajectory.duration + 2.0 * dt:
            return
        if self.phase == "grasp":
            if ring_lifted(self.geometry, view):
                if self.reposition_after_lift:
                    self._set_phase("reposition", view.t_s)
                else:
                    self._start_carry(view, "carry")
            else:
                self._grasp_again(view)
        elif self.phase == "carry":
            self._start_carry(view, "recarry")  # a correction for how the ring hangs on arrival
        elif self.phase == "recarry":
            self._start_release(view)
        elif self.phase == "release":
            if self.settle_s is None:
                self._set_phase("done", view.t_s)
            else:
                # The session ends the trial once the ring rests on the peg; give it a moment.
                self._trajectory = planner.Trajectory(pose, jaw, [planner.Waypoint(pose, jaw, self.settle_s)])
                self._plan_time = 0.0
                self._set_phase("settle", view.t_s)
        elif self.phase == "settle":
            self._grasp_again(view)  # the ring missed the peg: pick it up again

    def _grasp_again(self, view) -> None:
        if self._attempts < self.max_attempts:
            self._start_grasp(view, primary=False)
        else:
            self._set_phase(self.give_up_phase, view.t_s)
