"""What every runner reads from a peg-transfer scene's `MjModel`, once: ids, sizes, pegs.

`SceneGeometry` is the one place the scene's facts (the ring's walls, the board's top, the
pegs, the tool's joints and actuators) are derived from a model: the MJX env, the MuJoCo (C)
env, the scripted transfer and the interactive runtime all read them from here. Units are
MJCF's: metres and radians.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_peg import scene as scene_lib


# --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SceneGeometry:
    """Ids and sizes of a peg-transfer scene, read from its `MjModel` (metres, radians)."""

    actuators: np.ndarray
    """(8,) actuator ids in the order x, y, z, roll, wrist pitch, wrist yaw, jaw left, jaw right."""
    tool_qpos: np.ndarray
    """(6,) qpos addresses of the tool joints (x, y, z, roll, wrist pitch, wrist yaw)."""
    jaw_qpos: np.ndarray
    """(2,) qpos addresses of the jaws."""
    ring_qpos: int
    """qpos address of the ring's free joint (position, then quaternion)."""
    ring_dof: int
    """dof address of the ring's free joint."""
    ring_body: int
    """Body id of the ring."""
    tip_site: int
    """Site id of the tip (between the jaws; its x axis is the opening axis)."""
    wall_midpoints: np.ndarray
    """(num_sides, 3) wall midpoints in the ring's frame."""
    wall_normals: np.ndarray
    """(num_sides, 3) outward unit normals of the walls in the ring's frame."""
    ring_corners: np.ndarray
    """(8 num_sides, 3) corners of the walls' boxes in the ring's frame."""
    wall_height: float
    board_top: float
    pegs_xy: np.ndarray
    """(num_pegs, 2) peg centres."""
    peg_radius: float
    peg_top: float
    jaw_reach: float
    """How far the jaws' tips reach below the tip site (jaws parallel)."""
    roll_range: tuple[float, float]
    hole_inradius: float
    """Distance from the ring's centre to the inner face of each wall."""

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> SceneGeometry:
        """Reads the geometry of a scene built by `mjx_peg.scene` (or one with its names)."""

        def qpos_of(joint: str) -> int:
            return int(model.joint(joint).qposadr[0])

        ring = model.body(scene_lib.RING_BODY).id
        walls = [g for g in range(model.ngeom) if model.geom_bodyid[g] == ring]
        normals = np.stack([_quat_to_mat(model.geom_quat[g])[:, 0] for g in walls])
        half_thickness = float(model.geom_size[walls[0], 0])
        apothem = float(np.linalg.norm(model.geom_pos[walls[0], :2]))
        board = model.geom("board")
        pegs = [model.geom(g) for g in range(model.ngeom) if model.geom(g).name.startswith("peg_")]
        pegs.sort(key=lambda g: int(g.name.split("_")[1]))
        site = model.site(scene_lib.TIP_SITE)
        jaw = model.geom("jaw_left")
        jaw_body = model.body(int(jaw.bodyid[0]))
        if int(jaw_body.parentid[0]) != int(site.bodyid[0]):
            raise ValueError("model: the tip site and the jaws' hinges must share a body")
        jaw_bottom = jaw_body.pos[2] + jaw.pos[2] - jaw.size[2]
        free = model.joint("ring_free")
        return cls(
            actuators=np.array([model.actuator(a).id for a in scene_lib.ACTUATORS]),
            tool_qpos=np.array([qpos_of(j) for j in scene_lib.TOOL_JOINTS]),
            jaw_qpos=np.array([qpos_of(j) for j in scene_lib.JAW_JOINTS]),
            ring_qpos=int(free.qposadr[0]),
            ring_dof=int(free.dofadr[0]),
            ring_body=ring,
            tip_site=int(site.id),
            wall_midpoints=model.geom_pos[walls].copy(),
            wall_normals=normals,
            ring_corners=np.concatenate([_box_corners(model, g) for g in walls]),
            wall_height=2.0 * float(model.geom_size[walls[0], 2]),
            board_top=float(board.pos[2] + board.size[2]),
            pegs_xy=np.array([g.pos[:2] for g in pegs]),
            peg_radius=float(pegs[0].size[0]),
            peg_top=float(pegs[0].pos[2] + pegs[0].size[1]),
            jaw_reach=float(site.pos[2] - jaw_bottom),
            roll_range=tuple(float(r) for r in model.jnt_range[model.joint("roll").id]),
            hole_inradius=apothem - half_thickness,
        )


def _box_corners(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """(8, 3) corners of a box geom in its body's frame."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return model.geom_pos[geom] + (signs * model.geom_size[geom]) @ _quat_to_mat(model.geom_quat[geom]).T


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    return mat.reshape(3, 3)
