"""The relative, clutched mapping: no jump on engage or clutch release, scaling, limits."""

import math

import numpy as np
import pytest

from teleop.config import MappingConfig
from teleop.mapping import (
    MappingState,
    ToolCommand,
    engage,
    follow,
    grip_to_jaw,
    inverse_target,
    jaw_to_grip,
    limits_for,
    mapped_target,
    rate_limit,
    tool_angles,
    tool_rotation,
)
from teleop.rotations import quat_from_matrix as mat_to_quat
from teleop.rotations import quat_to_matrix as quat_to_mat

WORKSPACE = (-34.0, -30.0, 58.0, 30.0)
ANGLES = ((-120.0, 120.0), (-60.0, 60.0), (-60.0, 60.0))
JAWS = (-12.0, 35.0)
DT = 0.02


def quat_z(deg: float) -> np.ndarray:
    half = math.radians(deg) / 2
    return np.array([math.cos(half), 0.0, 0.0, math.sin(half)])


@pytest.fixture
def config():
    return MappingConfig(scale=0.5, max_speed_mm_s=1e6, max_angular_speed_deg_s=1e6, max_jaw_speed_deg_s=1e6)


@pytest.fixture
def limits(config):
    return limits_for(config, WORKSPACE, ANGLES, JAWS)


def tool(x=10.0, y=0.0, z=40.0, roll=20.0, jaw=14.0):
    return ToolCommand([x, y, z], [roll, 0.0, 0.0], jaw)


def test_rotation_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        angles = rng.uniform([-170, -80, -80], [170, 80, 80])
        np.testing.assert_allclose(tool_angles(tool_rotation(angles), angles[0]), angles, atol=1e-9)
        rotation = tool_rotation(angles)
        np.testing.assert_allclose(quat_to_mat(mat_to_quat(rotation)), rotation, atol=1e-12)
    # The roll is unwrapped near the reference: 190 degrees is not reported as -170.
    assert tool_angles(tool_rotation([190.0, 0, 0]), near_roll_deg=170.0)[0] == pytest.approx(190.0)


def test_no_jump_on_engage(config, limits):
    command = tool()
    hand = np.array([100.0, -40.0, 250.0])
    state, new = follow(config, limits, MappingState(), command, hand, quat_z(33.0), 0.0, False, DT)
    assert state.anchor is not None
    np.testing.assert_array_equal(new.position_mm, command.position_mm)
    np.testing.assert_array_equal(new.angles_deg, command.angles_deg)
    # Holding the hand still keeps the instrument exactly where it was.
    for _ in range(5):
        state, new = follow(config, limits, state, new, hand, quat_z(33.0), 0.0, False, DT)
    np.testing.assert_allclose(new.position_mm, command.position_mm, atol=1e-12)
    np.testing.assert_allclose(new.angles_deg, command.angles_deg, atol=1e-9)


def test_scaling_and_orientation(config, limits):
    anchor = engage(config, [0.0, 0.0, 0.0], quat_z(0.0), tool())
    target = mapped_target(config, limits, anchor, [10.0, -6.0, 4.0], quat_z(25.0), 1.0)
    np.testing.assert_allclose(target.position_mm, [15.0, -3.0, 42.0])  # 0.5 mm per mm
    np.testing.assert_allclose(target.angles_deg, [45.0, 0.0, 0.0], atol=1e-9)  # roll follows the hand's turn
    assert target.jaw_deg == pytest.approx(config.jaw_closed_deg)
    # The controller's frame is rotated into the world: 90 degrees about z maps +x to +y.
    turned = MappingConfig(scale=1.0, controller_to_world_wxyz=tuple(quat_z(90.0)))
    anchor = engage(turned, [0.0, 0.0, 0.0], quat_z(0.0), tool())
    target = mapped_target(turned, limits, anchor, [10.0, 0.0, 0.0], quat_z(0.0), 0.0)
    np.testing.assert_allclose(target.position_mm, [10.0, 10.0, 40.0], atol=1e-9)


def test_clutch_holds_and_release_does_not_jump(config, limits):
    command = tool()
    state, command = follow(config, limits, MappingState(), command, [0.0, 0, 0], quat_z(0), 0.0, False, DT)
    state, command = follow(config, limits, state, command, [20.0, 0, 0], quat_z(0), 0.0, False, DT)
    np.testing.assert_allclose(command.position_mm, [20.0, 0, 40.0])
    held = command
    # Clutch pressed: the hand moves back 60 mm and turns; the instrument holds.
    for x in np.linspace(20.0, -40.0, 7):
        state, command = follow(config, limits, state, command, [x, 5.0, 0], quat_z(-30), 0.0, True, DT)
        assert command is held and state.anchor is None
    # Released at a new hand pose: nothing jumps ...
    state, command = follow(config, limits, state, command, [-40.0, 5.0, 0], quat_z(-30), 0.0, False, DT)
    np.testing.assert_array_equal(command.position_mm, held.position_mm)
    np.testing.assert_array_equal(command.angles_deg, held.angles_deg)
    # ... and motion continues relative to the new hand pose.
    state, command = follow(config, limits, state, command, [-30.0, 5.0, 0], quat_z(-20), 0.0, False, DT)
    np.testing.assert_allclose(command.position_mm, [25.0, 0, 40.0])
    np.testing.assert_allclose(command.angles_deg, [30.0, 0, 0], atol=1e-9)


def test_workspace_and_joint_limits(config, limits):
    anchor = engage(config, [0.0, 0, 0], quat_z(0), tool())
    far = mapped_target(config, limits, anchor, [1000.0, -1000.0, -1000.0], quat_z(170), 0.0)
    np.testing.assert_allclose(far.position_mm, [58.0, -30.0, config.z_range_mm[0]])
    assert far.angles_deg[0] == pytest.approx(120.0)  # roll range
    # Coming back inside, the offset is the original one (clamping does not ratchet).
    back = mapped_target(config, limits, anchor, [2.0, 0, 0], quat_z(0), 0.0)
    np.testing.assert_allclose(back.position_mm, [11.0, 0, 40.0])
    # A wrist bend beyond its range is clamped.
    bent = np.array([math.cos(math.radians(40)), math.sin(math.radians(40)), 0, 0])  # 80 degrees about x
    target = mapped_target(config, limits, anchor, [0.0, 0, 0], bent, 0.0)
    assert target.angles_deg[1] == pytest.approx(60.0)


def test_speed_limits():
    config = MappingConfig(max_speed_mm_s=100.0, max_angular_speed_deg_s=90.0, max_jaw_speed_deg_s=300.0)
    previous = tool(roll=0.0)
    target = ToolCommand([110.0, 0, 40.0], [50.0, -50.0, 1.0], -12.0)
    limited = rate_limit(config, previous, target, 0.1)
    np.testing.assert_allclose(limited.position_mm, [20.0, 0, 40.0])  # 100 mm/s for 0.1 s along the line
    np.testing.assert_allclose(limited.angles_deg, [9.0, -9.0, 1.0])
    assert limited.jaw_deg == pytest.approx(-12.0)  # 26 degrees: within 300 deg/s for 0.1 s
    assert rate_limit(config, previous, target, 0.05).jaw_deg == pytest.approx(-1.0)  # 15 degrees of 26
    # Within the limits the target is reached at once.
    assert rate_limit(config, previous, tool(x=11.0, roll=0.0), 0.1).close_to(tool(x=11.0, roll=0.0))


def test_grip_and_inverse(config, limits):
    assert grip_to_jaw(config, 0.0) == config.jaw_open_deg and grip_to_jaw(config, 1.0) == config.jaw_closed_deg
    assert jaw_to_grip(config, grip_to_jaw(config, 0.3)) == pytest.approx(0.3)
    turned = MappingConfig(scale=0.4, controller_to_world_wxyz=tuple(quat_z(30.0)))
    anchor = engage(turned, [5.0, 6.0, 7.0], quat_z(10.0), tool())
    wanted = ToolCommand([0.0, 12.0, 20.0], [-35.0, 0.0, 0.0], 0.0)
    position, quat = inverse_target(turned, anchor, wanted)
    back = mapped_target(turned, limits, anchor, position, quat, 0.5)
    np.testing.assert_allclose(back.position_mm, wanted.position_mm, atol=1e-9)
    np.testing.assert_allclose(back.angles_deg, wanted.angles_deg, atol=1e-9)


def test_config_validation():
    with pytest.raises(ValueError, match="scale"):
        MappingConfig(scale=0.0)
    with pytest.raises(ValueError, match="controller_to_world_wxyz"):
        MappingConfig(controller_to_world_wxyz=(1.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="z_range_mm"):
        MappingConfig(z_range_mm=(50.0, 10.0))
