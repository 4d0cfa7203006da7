"""Simulated operators: what a simulated person does with the controller, apart from the input devices.

`teleop.devices` holds what produces controller samples from hardware or files (keyboard,
handheld, IMU, pedal, recordings); an operator here decides how a simulated person moves the
hand, and answers the session with controller samples through the same `Device` interface:

- `ScriptedOperator` (`teleop.operators.scripted`): a deterministic person for tests and headless runs;
- `SimulatedParticipant` (`teleop.operators.participant`): the user study's participant, with
  human reaction and movement times, endpoint errors and tremor;
- `PlanFollower` (`teleop.operators.plan`): what both share, the hand following the planned
  instrument moves of a transfer through the inverse of the mapping.
"""

from teleop.operators.participant import ParticipantParams, SimulatedParticipant, draw_participant
from teleop.operators.plan import PlanFollower, hand_for_pose, planner_pose, ring_lifted
from teleop.operators.scripted import OperatorConfig, ScriptedOperator

__all__ = [
    "OperatorConfig",
    "ParticipantParams",
    "PlanFollower",
    "ScriptedOperator",
    "SimulatedParticipant",
    "draw_participant",
    "hand_for_pose",
    "planner_pose",
    "ring_lifted",
]
