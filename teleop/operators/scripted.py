"""A scripted operator: a `Device` whose hand grasps and transfers the ring through the mapping.

It stands in for a person in tests and headless runs. It never holds the simulation: the
session hands it a read-only `SessionView` after every tick (`observe`), and it answers with
controller samples (`latest`). Its brain is `mjx_peg.scripted`'s planner: it plans the
instrument's moves (grasp the wall nearest the tip, lift, carry, place, release) and turns
each planned instrument pose into a hand pose through the inverse of the mapping, from the
poses it remembers at engagement, as a person moves the hand to move the tool (the plans are
followed by `teleop.operators.plan.PlanFollower`, which it shares with the study's simulated
participant, `teleop.operators.participant`).

Its behaviour in a semi-autonomous trial follows the paper: it keeps its hand still while the
policy drives (AUTO); once the policy hands over (or if it takes longer than `patience_s`) it
makes a deliberate move of the hand (`nudge`) that overrides, and from the moment the
session is in MANUAL it does the precision part. In a manual trial it starts at once. The
plan's clock runs only while the session is in MANUAL, and the hand keeps still otherwise
(HOLD on a fault, CLUTCH), so a recovered mapping continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from mjx_peg import scripted as planner
from mjx_peg.dimensions import MM
from teleop import mapping as mapping_lib
from teleop.autonomy import Mode
from teleop.config import MappingConfig
from teleop.devices.base import ControllerSample, Device
from teleop.operators.plan import PlanFollower, planner_pose


@dataclasses.dataclass(frozen=True)
class OperatorConfig:
    """How the scripted operator behaves."""

    patience_s: float = 4.0
    """In AUTO, take over after this long even if the policy has not handed over."""
    reaction_s: float = 0.3
    """Delay between seeing the handover (or a wait) and starting to move."""
    nudge_speed_mm_s: float = 120.0
    """Speed of the hand's deliberate override move (towards the ring)."""
    hand_start_mm: tuple[float, float, float] = (0.0, 0.0, 200.0)
    """Where the hand is (the controller's frame) at the start."""
    transfer: planner.TransferConfig = dataclasses.field(
        default_factory=lambda: planner.TransferConfig(wall_choice="nearest", grasp_jitter_mm=0.0)
    )
    """Speeds, heights and jaw angles of the planned instrument moves."""
    reposition_after_lift: bool = False
    """After lifting the ring, press the clutch and bring the hand back towards its start."""
    reposition_s: float = 0.4
    """How long the clutched repositioning lasts."""
    max_grasp_attempts: int = 3
    """Grasps tried before giving up (the trial then runs into its time limit)."""

    def __post_init__(self):
        for name in ("patience_s", "nudge_speed_mm_s", "reposition_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be positive")
        if self.reaction_s < 0:
            raise ValueError("reaction_s: must be non-negative")
        if len(self.hand_start_mm) != 3:
            raise ValueError("hand_start_mm: must be (x, y, z)")
        if self.max_grasp_attempts < 1:
            raise ValueError("max_grasp_attempts: must be at least 1")


class ScriptedOperator(PlanFollower, Device):
    """A simulated person holding the handheld controller.

    Args:
        geometry: the scene's static geometry (`mjx_peg.geometry.SceneGeometry.from_model`).
        mapping: the session's mapping config (the operator inverts it).
        config: its behaviour.
        clock: the clock that stamps its samples (the session's `SimulatedClock` headless).
    """

    name = "scripted"

    def __init__(
        self,
        geometry: planner.SceneGeometry,
        mapping: MappingConfig | None = None,
        config: OperatorConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        mapping = mapping if mapping is not None else MappingConfig()
        config = config if config is not None else OperatorConfig()
        super().__init__(
            geometry,
            mapping,
            max_attempts=config.max_grasp_attempts,
            reposition_after_lift=config.reposition_after_lift,
        )
        self.config = config
        self.clock = clock
        self._position = np.array(config.hand_start_mm, float)
        self._quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._grip = mapping_lib.jaw_to_grip(mapping, config.transfer.jaw_open_deg)
        self._clutch = False
        self._trial = None
        self.override_started_s: list[float] = []
        """Session times at which the operator began an override move."""
        self._reset_trial(None, 0.0)

    # ----------------------------------------------------------------------------------
    def _reset_trial(self, trial, t_s: float) -> None:
        self._trial = trial
        self._trial_start_s = t_s
        self.phase = "wait"
        """"wait", "react", "nudge", "grasp", "reposition", "carry", "recarry", "release", "done"."""
        self._phase_start_s = t_s
        self._reset_plan()
        self._last_mode: Mode | None = None
        self._last_t = t_s
        self._clutch = False

    def latest(self) -> ControllerSample:
        """The hand's current pose, stamped now."""
        return ControllerSample(
            timestamp_s=self.clock(),
            position_mm=self._position.copy(),
            orientation_wxyz=self._quat.copy(),
            clutch=self._clutch,
            grip=self._grip,
        )

    # ----------------------------------------------------------------------------------
    def observe(self, view) -> None:
        """Sees the session after a tick (a `teleop.runtime.SessionView`) and moves the hand."""
        if view.trial != self._trial:
            self._reset_trial(view.trial, view.t_s - 1e-9)
        dt = max(0.0, view.t_s - self._last_t)
        self._last_t = view.t_s
        mode = view.mode
        engaged_now = mode is Mode.MANUAL and self._last_mode is not Mode.MANUAL
        self._last_mode = mode
        if engaged_now:
            # The session has just recorded this hand pose and its command: so does the operator.
            self._anchor = mapping_lib.engage(self.mapping, self._position, self._quat, view.command)
            if self.phase in ("wait", "react", "nudge"):
                self._start_grasp(view, primary=True)
            elif self.phase == "reposition":
                self._start_carry(view, "carry")

        if self.phase == "wait":
            waiting = mode is Mode.HOLD and view.hold_reason in ("handover", "auto looping", "auto gave up", "start")
            impatient = mode is Mode.AUTO and view.t_s - self._trial_start_s >= self.config.patience_s
            if waiting or impatient:
                self._set_phase("react", view.t_s)
        elif self.phase == "react":
            if view.t_s - self._phase_start_s >= self.config.reaction_s:
                self._set_phase("nudge", view.t_s)
                self.override_started_s.append(view.t_s)
        elif self.phase == "nudge":
            self._nudge(view, dt)
        elif self.phase == "reposition":
            self._reposition(view, dt)
        elif self.phase in self.PLAN_PHASES and mode is Mode.MANUAL:
            self.follow_plan(view, dt)

    def _set_phase(self, phase: str, t_s: float) -> None:
        self.phase = phase
        self._phase_start_s = t_s

    def _plan(self, phase: str, waypoints, view) -> None:
        self._trajectory = planner.Trajectory(*planner_pose(view.command), waypoints)
        self._plan_time = 0.0
        self._set_phase(phase, view.t_s)

    def _start_grasp(self, view, primary: bool) -> None:  # every grasp aimed alike
        g, cfg = self.geometry, self.config.transfer
        ring_pos, ring_mat = view.ring_mm * MM, view.ring_rotation
        midpoints, _ = planner.wall_grasp_points(g, ring_pos, ring_mat)
        wall = int(np.argmin(np.linalg.norm(midpoints[:, :2] - view.tip_mm[:2] * MM, axis=-1)))
        waypoints, self._drop = planner.plan_grasp(g, cfg, planner_pose(view.command), ring_pos, ring_mat, wall)
        self._attempts += 1
        self._plan("grasp", waypoints, view)

    def _start_carry(self, view, phase: str) -> None:
        offset = (view.ring_mm[:2] - view.tip_mm[:2]) * MM
        destination = view.target_peg_mm * MM
        waypoints = planner.plan_carry(
            self.geometry, self.config.transfer, planner_pose(view.command), offset, destination, self._drop
        )
        self._plan(phase, waypoints, view)

    def _start_release(self, view) -> None:
        offset = (view.ring_mm[:2] - view.tip_mm[:2]) * MM
        destination = view.target_peg_mm * MM
        waypoints = planner.plan_release(
            self.geometry, self.config.transfer, planner_pose(view.command), offset, destination, self._drop
        )
        self._plan("release", waypoints, view)

    def _nudge(self, view, dt: float) -> None:
        """A deliberate move of the hand towards the ring (in the world), to take over."""
        towards = view.ring_mm - view.tip_mm
        towards[2] = 0.0
        norm = np.linalg.norm(towards)
        direction_world = towards / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
        direction, _ = mapping_lib.world_to_controller(self.mapping, direction_world)
        self._position = self._position + self.config.nudge_speed_mm_s * dt * direction

    def _reposition(self, view, dt: float) -> None:
        """Clutch pressed, the hand drifts back towards its start; then the clutch is released."""
        elapsed = view.t_s - self._phase_start_s
        if elapsed < self.config.reposition_s:
            self._clutch = True
            home = np.array(self.config.hand_start_mm, float)
            step = home - self._position
            reach = self.config.nudge_speed_mm_s * dt
            distance = float(np.linalg.norm(step))
            if distance > 1e-9:
                self._position = self._position + step * min(1.0, reach / distance)
        else:
            self._clutch = False  # the session re-engages; `observe` then plans the carry
