"""The peg-transfer scene as MJCF, built from `mjx_peg.dimensions`, and its loader.

`build_scene_xml` writes the scene for a set of dimensions; the files in `mjx_peg/assets/`
are its output for the named layouts (`mjx-peg scene --write` regenerates them, and a test
checks that they are current). `load_scene` reads any MJCF file and checks that it carries
what the task needs, naming the file in every error.
"""

from __future__ import annotations

import math
import pathlib

import mujoco
import numpy as np

from mjx_peg.dimensions import MM, SceneDimensions, scene_dimensions

ASSETS_DIR = pathlib.Path(__file__).parent / "assets"

# Names the task relies on: the environment, the renderer and the runtime look them up.
CAMERA = "endoscope"
RING_BODY = "ring"
TIP_SITE = "tip"
TOOL_JOINTS = ("tool_x", "tool_y", "tool_z", "roll", "wrist_pitch", "wrist_yaw")
JAW_JOINTS = ("jaw_left", "jaw_right")
ACTUATORS = (*TOOL_JOINTS, *JAW_JOINTS)

# Contact bits: static world geoms touch the ring, the ring touches the tool.
_STATIC, _RING, _TOOL = 1, 2, 4


def _v(*values: float, scale: float = MM) -> str:
    return " ".join(f"{scale * v:.6g}" for v in values)


def _camera_xyaxes(position: np.ndarray, look_at: np.ndarray) -> np.ndarray:
    """The camera's x and y axes for a camera at `position` that looks at `look_at`."""
    backward = position - look_at
    backward /= np.linalg.norm(backward)
    x_axis = np.cross([0.0, 0.0, 1.0], backward)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(backward, x_axis)
    return np.concatenate([x_axis, y_axis])


def asset_path(layout: str = "paper") -> pathlib.Path:
    """Path of the shipped scene file for a named layout."""
    scene_dimensions(layout)  # validates the name
    return ASSETS_DIR / f"peg_transfer_{layout}.xml"


def build_scene_xml(dims: SceneDimensions) -> str:
    """The MJCF text of the scene with the given dimensions."""
    board, ring, tool, cam, layout = dims.board, dims.ring, dims.instrument, dims.camera, dims.layout
    board_top = board.size[2]
    wrist_height = 0.5 * tool.jaw_length + tool.clevis_size[2]  # wrist pivot above the tip
    lines = [
        '<mujoco model="peg_transfer">',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" noslip_iterations="3"/>',
        '  <visual><global offwidth="640" offheight="480"/><quality shadowsize="0"/></visual>',
        "  <default>",
        # Contacts reach full stiffness within 0.2 mm (solimp): the jaws squeezing the light
        # ring sink about 0.15 mm into its 2 mm wall (0.4 mm with a softer 0.95 0.99 0.5 mm).
        '    <geom solref="0.004 1" solimp="0.99 0.998 0.0002" friction="1.2 0.01 0.001" condim="4"/>',
        '    <site group="4"/>',
        "  </default>",
        "  <asset>",
        '    <material name="table" rgba="0.55 0.55 0.58 1"/>',
        '    <material name="board" rgba="0.12 0.36 0.2 1"/>',
        '    <material name="peg" rgba="0.7 0.7 0.66 1"/>',
        '    <material name="ring" rgba="1.0 0.85 0.2 1"/>',
        '    <material name="shaft" rgba="0.2 0.2 0.22 1"/>',
        '    <material name="metal" rgba="0.04 0.04 0.05 1"/>',
        '    <material name="clevis" rgba="0.95 0.95 0.97 1"/>',
        "  </asset>",
        "  <worldbody>",
        f'    <light name="top" directional="true" pos="{_v(0, 0, 500)}" dir="0 0 -1"/>',
    ]
    xyaxes = _camera_xyaxes(np.array(cam.position, float), np.array(cam.look_at, float))
    lines.append(
        f'    <camera name="{CAMERA}" pos="{_v(*cam.position)}" '
        f'xyaxes="{_v(*xyaxes, scale=1.0)}" fovy="{cam.fovy_deg:.6g}"/>'
    )
    static = f'contype="{_STATIC}" conaffinity="{_RING}"'
    tx, ty, tz = dims.table_size
    lines.append(
        f'    <geom name="table" type="box" size="{_v(tx / 2, ty / 2, tz / 2)}" '
        f'pos="{_v(0, 0, -tz / 2)}" material="table" {static}/>'
    )
    bx, by, bz = board.size
    lines.append(
        f'    <geom name="board" type="box" size="{_v(bx / 2, by / 2, bz / 2)}" '
        f'pos="{_v(*board.center, bz / 2)}" material="board" {static}/>'
    )
    for i, (px, py) in enumerate(layout.pegs):
        lines.append(
            f'    <geom name="peg_{i}" type="cylinder" '
            f'size="{_v(board.peg_radius, board.peg_height / 2)}" '
            f'pos="{_v(px, py, board_top + board.peg_height / 2)}" material="peg" {static}/>'
        )
    # The ring starts on position 1; the environment and the runtime place it where they need.
    rx, ry = layout.pegs[layout.positions[0]]
    lines += [
        f'    <body name="{RING_BODY}" pos="{_v(rx, ry, board_top + ring.wall_height / 2)}">',
        '      <freejoint name="ring_free"/>',
    ]
    outer_length = 2.0 * (ring.apothem + ring.wall_thickness / 2) * math.tan(math.pi / ring.num_sides)
    wall_mass = ring.mass_g * 1e-3 / ring.num_sides
    for i in range(ring.num_sides):
        normal = 2.0 * math.pi * i / ring.num_sides
        lines.append(
            f'      <geom name="ring_wall_{i}" type="box" '
            f'size="{_v(ring.wall_thickness / 2, outer_length / 2, ring.wall_height / 2)}" '
            f'pos="{_v(ring.apothem * math.cos(normal), ring.apothem * math.sin(normal), 0)}" '
            f'euler="0 0 {normal:.9g}" mass="{wall_mass:.6g}" material="ring" '
            f'contype="{_RING}" conaffinity="{_STATIC | _TOOL}"/>'
        )
    lines.append("    </body>")

    tool_geom = f'contype="{_TOOL}" conaffinity="{_RING}"'
    (x0, y0, x1, y1), h = layout.workspace, layout.tip_height
    roll_lo, roll_hi = (math.radians(a) for a in tool.roll_range_deg)
    wrist_lo, wrist_hi = (math.radians(a) for a in tool.wrist_range_deg)
    jaw_lo, jaw_hi = (math.radians(a) for a in tool.jaw_range_deg)
    cx, cy, cz = tool.clevis_size
    shaft_mass = 0.8 * tool.mass_g * 1e-3
    small_mass = 0.05 * tool.mass_g * 1e-3
    jaw_offset = 0.5 * (tool.jaw_gap + tool.jaw_thickness)
    lines += [
        '    <body name="instrument" pos="0 0 0" gravcomp="1">',
        f'      <inertial pos="0 0 0" mass="{small_mass:.6g}" diaginertia="1e-7 1e-7 1e-7"/>',
        f'      <joint name="tool_x" type="slide" axis="1 0 0" range="{_v(x0 - 10, x1 + 10)}" armature="0.02"/>',
        f'      <joint name="tool_y" type="slide" axis="0 1 0" range="{_v(y0 - 10, y1 + 10)}" armature="0.02"/>',
        f'      <joint name="tool_z" type="slide" axis="0 0 1" range="{_v(0, h + 40)}" armature="0.02"/>',
        '      <body name="shaft" gravcomp="1">',
        f'        <joint name="roll" type="hinge" axis="0 0 1" range="{roll_lo:.6g} {roll_hi:.6g}" armature="1e-4"/>',
        f'        <geom name="shaft" type="cylinder" '
        f'size="{_v(tool.shaft_radius, tool.shaft_length / 2)}" '
        f'pos="{_v(0, 0, wrist_height + tool.shaft_length / 2)}" mass="{shaft_mass:.6g}" '
        f'material="shaft" {tool_geom}/>',
        f'        <body name="wrist" pos="{_v(0, 0, wrist_height)}" gravcomp="1">',
        f'          <joint name="wrist_pitch" type="hinge" axis="1 0 0" '
        f'range="{wrist_lo:.6g} {wrist_hi:.6g}" armature="1e-4"/>',
        f'          <joint name="wrist_yaw" type="hinge" axis="0 1 0" '
        f'range="{wrist_lo:.6g} {wrist_hi:.6g}" armature="1e-4"/>',
        f'          <geom name="clevis" type="box" size="{_v(cx / 2, cy / 2, cz / 2)}" '
        f'pos="{_v(0, 0, -cz / 2)}" mass="{small_mass:.6g}" material="clevis" {tool_geom}/>',
        f'          <site name="{TIP_SITE}" pos="{_v(0, 0, -wrist_height)}" size="0.001"/>',
    ]
    for side, sign, axis in (("left", -1.0, "0 1 0"), ("right", 1.0, "0 -1 0")):
        lines += [
            f'          <body name="jaw_{side}" pos="{_v(sign * jaw_offset, 0, -cz)}" gravcomp="1">',
            f'            <joint name="jaw_{side}" type="hinge" axis="{axis}" '
            f'range="{jaw_lo:.6g} {jaw_hi:.6g}" armature="2e-5"/>',
            f'            <geom name="jaw_{side}" type="box" '
            f'size="{_v(tool.jaw_thickness / 2, tool.jaw_width / 2, tool.jaw_length / 2)}" '
            f'pos="{_v(0, 0, -tool.jaw_length / 2)}" mass="{small_mass:.6g}" material="metal" '
            f"{tool_geom}/>",
            "          </body>",
        ]
    lines += ["        </body>", "      </body>", "    </body>", "  </worldbody>", "  <actuator>"]
    # Position servos near critical damping, about 250 rad/s for the arm (0.08 kg, armature
    # included, on each slide; 1e-4 kg m^2 on roll) and 160 rad/s for the jaws (2e-5 kg m^2).
    # With kp explicit and kv implicit at the 2 ms step, kv = 2 sqrt(kp m) still overshoots
    # by 1%; 5% more damping keeps it under 0.5% and settles a step to 1% in about 20 ms.
    for joint, kp, kv in (
        ("tool_x", 5000.0, 42.0),
        ("tool_y", 5000.0, 42.0),
        ("tool_z", 5000.0, 42.0),
        ("roll", 6.0, 0.05),
        ("wrist_pitch", 6.0, 0.05),
        ("wrist_yaw", 6.0, 0.05),
        ("jaw_left", 0.5, 0.0063),
        ("jaw_right", 0.5, 0.0063),
    ):
        lines.append(f'    <position name="{joint}" joint="{joint}" kp="{kp:g}" kv="{kv:g}" inheritrange="1"/>')
    lines += ["  </actuator>", "</mujoco>", ""]
    return "\n".join(lines)


class SceneFileError(ValueError):
    """A scene file is missing, malformed, or lacks what the task needs."""


def load_scene(path: str | pathlib.Path) -> mujoco.MjModel:
    """Loads an MJCF scene file and checks that it has the task's camera, ring and tool.

    Raises:
        SceneFileError: naming the file, if it is missing, not valid MJCF, or incomplete.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise SceneFileError(f"scene file {path}: no such file")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as error:  # MuJoCo reports parse and compile errors as ValueError
        message = str(error).strip().splitlines()
        raise SceneFileError(f"scene file {path}: not a valid MJCF scene: {' '.join(message)}") from None
    required = [
        (mujoco.mjtObj.mjOBJ_CAMERA, CAMERA),
        (mujoco.mjtObj.mjOBJ_BODY, RING_BODY),
        (mujoco.mjtObj.mjOBJ_SITE, TIP_SITE),
    ]
    required += [(mujoco.mjtObj.mjOBJ_JOINT, name) for name in (*TOOL_JOINTS, *JAW_JOINTS)]
    required += [(mujoco.mjtObj.mjOBJ_ACTUATOR, name) for name in ACTUATORS]
    missing = [name for kind, name in required if mujoco.mj_name2id(model, kind, name) < 0]
    if missing:
        raise SceneFileError(f"scene file {path}: missing required element(s) {', '.join(missing)}")
    return model


def write_assets() -> list[pathlib.Path]:
    """Regenerates the shipped scene files from the default dimensions."""
    written = []
    for layout in ("paper", "fls"):
        path = asset_path(layout)
        path.write_text(build_scene_xml(scene_dimensions(layout)))
        written.append(path)
    return written
